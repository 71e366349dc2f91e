#include "rd_profile.h"

#include <stdlib.h>
#include <string.h>

#include "rt_bvh.h"

void rd_skel_layout(rt_skeleton *s)
{
	static const unsigned char root[6] = {RT_CH_XPOS, RT_CH_YPOS, RT_CH_ZPOS,
					      RT_CH_ZROT, RT_CH_YROT, RT_CH_XROT};
	static const unsigned char rest[3] = {RT_CH_ZROT, RT_CH_YROT, RT_CH_XROT};
	int base = 0;
	for (int j = 0; j < s->njoints; j++) {
		rt_joint *J = &s->joints[j];
		J->nchan = j == 0 ? 6 : 3;
		memcpy(J->chan, j == 0 ? root : rest, (size_t)J->nchan);
		J->chan_base = base;
		base += J->nchan;
	}
	s->nchannels = base;
}

void rd_skel_to_yup(rt_skeleton *s)
{
	for (int j = 0; j < s->njoints; j++) {
		rd_to_yup(s->joints[j].offset);
		rd_to_yup(s->joints[j].end_offset);
	}
}

/* FNV-1a 64 */
static uint64_t fnv(uint64_t h, const void *p, size_t n)
{
	const unsigned char *b = p;
	for (size_t i = 0; i < n; i++) {
		h ^= b[i];
		h *= 0x100000001b3ull;
	}
	return h;
}

static uint64_t fingerprint(const rd_profile *p)
{
	uint64_t h = 0xcbf29ce484222325ull;
	h = fnv(h, p->def.target, strlen(p->def.target) + 1);
	h = fnv(h, p->def.map, strlen(p->def.map) + 1);
	for (int i = 0; i < p->def.nscales; i++)
		h = fnv(h, p->def.scales[i], strlen(p->def.scales[i]) + 1);
	if (p->has_target) {
		/* the file's content, not its name: an edited target BVH is
		 * a changed profile */
		const rt_skeleton *s = &p->tgt;
		h = fnv(h, &s->njoints, sizeof s->njoints);
		for (int j = 0; j < s->njoints; j++) {
			const rt_joint *J = &s->joints[j];
			h = fnv(h, J->name, strlen(J->name) + 1);
			h = fnv(h, &J->parent, sizeof J->parent);
			h = fnv(h, J->offset, sizeof J->offset);
			h = fnv(h, &J->nchan, sizeof J->nchan);
			h = fnv(h, J->chan, (size_t)J->nchan);
		}
	}
	if (p->has_map)
		for (int i = 0; i < p->map.n; i++) {
			h = fnv(h, p->map.src[i], strlen(p->map.src[i]) + 1);
			h = fnv(h, p->map.tgt[i], strlen(p->map.tgt[i]) + 1);
		}
	return h;
}

static int load_one(rd_profile *p, const rd_profile_def *d, rt_err *err)
{
	memset(p, 0, sizeof *p);
	p->def = *d;
	if (d->target[0]) {
		rt_err e;
		if (rt_bvh_load_skeleton(d->target, &p->tgt, &e))
			return rt_err_set(err, RT_ERR_PARSE, "profile %s: %s", d->name, e.msg);
		for (int i = 0; i < d->nscales; i++)
			if (rt_skel_scale_arg(&p->tgt, d->scales[i], &e) < 0)
				return rt_err_set(err, RT_ERR_PARSE, "profile %s: %s: %s", d->name,
						  d->target, e.msg);
		for (int j = 0; j < p->tgt.njoints; j++) {
			rt_joint *J = &p->tgt.joints[j];
			p->has_end[j] = (unsigned char)J->has_end;
			memcpy(p->end_offset[j], J->end_offset, sizeof J->end_offset);
			J->has_end = 0; /* matched without; rd_profile_rig */
		}
		p->has_target = 1;
	}
	if (d->map[0]) {
		rt_err e;
		if (rt_namemap_load(d->map, &p->map, &e))
			return rt_err_set(err, RT_ERR_PARSE, "profile %s: %s", d->name, e.msg);
		p->has_map = 1;
	}
	p->fingerprint = fingerprint(p);
	return 0;
}

int rd_profiles_load(rd_profiles *out, const rd_config *c, rt_err *err)
{
	out->n = 0;
	out->p = calloc((size_t)c->nprofiles, sizeof *out->p);
	if (!out->p)
		return rt_err_set(err, RT_ERR_NOMEM, "out of memory for profiles");
	for (int i = 0; i < c->nprofiles; i++) {
		int rc = load_one(&out->p[i], &c->profiles[i], err);
		if (rc) {
			rd_profiles_free(out);
			return rc;
		}
		out->n++;
	}
	return 0;
}

void rd_profiles_free(rd_profiles *ps)
{
	free(ps->p);
	ps->p = NULL;
	ps->n = 0;
}

const rd_profile *rd_profiles_find(const rd_profiles *ps, const char *name)
{
	for (int i = 0; i < ps->n; i++)
		if (!strcmp(ps->p[i].def.name, name))
			return &ps->p[i];
	return NULL;
}

int rd_profile_rig(const rd_profile *p, const rt_skeleton *src, int up_z, const char *stream,
		   rt_rig *rig, rt_err *err)
{
	/* big: a skeleton is ~30 KB; not on the stack of a daemon that
	 * also runs FK there */
	rt_skeleton *tgt = malloc(sizeof *tgt);
	if (!tgt)
		return rt_err_set(err, RT_ERR_NOMEM, "out of memory");
	int map[RT_MAX_JOINTS];
	int rc = 0;
	if (p->has_target) {
		/* End Sites take part where both skeletons have them: match
		 * without them (rt_match_joints wants them equal), then keep
		 * the target's End Sites whose source joint has one too */
		rt_skeleton *bare = malloc(sizeof *bare);
		if (!bare) {
			free(tgt);
			return rt_err_set(err, RT_ERR_NOMEM, "out of memory");
		}
		*bare = *src;
		for (int j = 0; j < bare->njoints; j++)
			bare->joints[j].has_end = 0;
		*tgt = p->tgt;
		if (up_z)
			rd_skel_to_yup(tgt);
		rc = rt_match_joints(bare, tgt, p->has_map ? &p->map : NULL, p->def.target, map, err);
		free(bare);
		if (rc > 0)
			rc = 0;
		for (int j = 0; !rc && j < tgt->njoints; j++) {
			rt_joint *T = &tgt->joints[j];
			T->has_end = p->has_end[j] && src->joints[map[j]].has_end;
			for (int i = 0; i < 3; i++)
				T->end_offset[i] = p->end_offset[j][i];
			if (up_z)
				rd_to_yup(T->end_offset);
		}
	} else {
		*tgt = *src;
		for (int j = 0; j < tgt->njoints; j++)
			map[j] = j;
		for (int i = 0; i < p->def.nscales && !rc; i++) {
			rt_err e;
			if (rt_skel_scale_arg(tgt, p->def.scales[i], &e) < 0)
				rc = rt_err_set(err, RT_ERR_INVALID, "stream %s, profile %s: %s",
						stream, p->def.name, e.msg);
		}
	}
	if (!rc)
		rc = rt_rig_build(rig, src, tgt, map, err);
	free(tgt);
	if (rc)
		return rc;

	/* Legs for root placement: the two lowest leaves of the announced
	 * skeleton at rest (its offsets; Y up by now). */
	double (*pos)[3] = calloc(RT_MAX_JOINTS, sizeof *pos);
	double (*end)[3] = calloc(RT_MAX_JOINTS, sizeof *end);
	double (*pts)[3] = calloc(RT_MAX_POINTS, sizeof *pts);
	if (!pos || !end || !pts) {
		free(pos);
		free(end);
		free(pts);
		rt_rig_free(rig);
		return rt_err_set(err, RT_ERR_NOMEM, "out of memory");
	}
	rt_skel_fk(src, NULL, pos, NULL, end);
	rt_rig_src_points(rig, (const double(*)[3])pos, (const double(*)[3])end, pts);
	rt_rig_set_reference(rig, (const double(*)[3])pts);
	free(pos);
	free(end);
	free(pts);
	return 0;
}
