/* retarget: avatars as targets of the offline tool (see avatar_out.h). */
#include "avatar_out.h"

#include <locale.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>

#include "rt_bvh.h"
#include "rt_math.h"

int avatar_target_load(avatar_target *av, const rt_skeleton *src, const char *src_name,
		       const char *path, const char *map_path, const char *node_map_path,
		       rt_skeleton *tgt, int map[RT_MAX_JOINTS], rt_err *err)
{
	static rt_namemap nm, tm;
	int rc;
	if (node_map_path && (rc = rt_namemap_load(node_map_path, &tm, err)))
		return rc;
	if ((rc = rt_avatar_load_map(path, node_map_path ? &tm : NULL, &av->a, err)))
		return rc;
	if (map_path && (rc = rt_namemap_load(map_path, &nm, err)))
		return rc;
	if ((rc = rt_humanoid_guess(src, map_path ? &nm : NULL, src_name, &av->hm, err)))
		return rc;
	if ((rc = rt_avatar_rig_build(&av->a, src, &av->hm, &av->ar, err)))
		return rc;
	*tgt = av->ar.tgt;
	memcpy(map, av->ar.map, sizeof(int) * RT_MAX_JOINTS);
	return 0;
}

void avatar_print_map(const avatar_target *av, const rt_skeleton *src, FILE *f)
{
	const rt_avatar *a = &av->a;
	fprintf(f, "source skeleton: %s (%d joints)\n", av->hm.family, src->njoints);
	fprintf(f, "avatar: %s (%s, %d humanoid bones, %.3f m tall)\n", a->path,
		a->vrm == 1 ? "VRM 1.0" : a->vrm == 0 ? "VRM 0.x" : "glTF", a->skel.njoints,
		a->height);
	fprintf(f, "%-24s %-24s %s\n", "# bone", "source joint", "avatar");
	for (int b = 0; b < RT_HB_COUNT; b++) {
		int j = av->hm.joint[b];
		int has = a->joint_of[b] >= 0;
		if (j < 0 && !has)
			continue;
		fprintf(f, "%-24s %-24s %s\n", rt_hb_name(b), j >= 0 ? src->joints[j].name : "-",
			!has		      ? "absent (not driven)"
			: j < 0		      ? "follows its parent"
			: av->ar.bone_of[j] == b ? "driven"
					      : "follows its parent (zero-length in the source)");
	}
	static const char *const sb[RT_SURF_COUNT] = {"head", "head", "leftHand", "rightHand"};
	for (int k = 0; k < RT_SURF_COUNT; k++) {
		fprintf(f, "surface %-12s avatar %.4f %.4f %.4f (%s)", rt_surf_name(k), a->surf[k][0],
			a->surf[k][1], a->surf[k][2], a->surf_mesh[k] ? "mesh" : "bones");
		int j = rt_skel_find(&av->ar.src, rt_surf_name(k));
		if (j >= src->njoints) {
			const rt_joint *J = &av->ar.src.joints[j];
			fprintf(f, "; source: %s + %.5g %.5g %.5g\n", av->ar.src.joints[J->parent].name,
				J->offset[0], J->offset[1], J->offset[2]);
		} else {
			int hj = av->hm.joint[rt_hb_find(sb[k])];
			fprintf(f, "; source: %s\n",
				hj < 0 ? "-" : k == RT_SURF_HEAD_TOP ? "its head End Site"
								       : "its farthest End Site past the hand");
		}
	}
	fprintf(f, "# source joints not mapped (carried by the bone chain they are on):");
	int n = 0;
	for (int j = 0; j < src->njoints; j++)
		if (av->ar.bone_of[j] < 0)
			fprintf(f, "%s%s", n++ ? ", " : " ", src->joints[j].name);
	fprintf(f, "%s\n", n ? "" : " none");
}

avatar_format avatar_format_of(const char *path)
{
	const char *dot = strrchr(path, '.');
	return dot && !strcasecmp(dot, ".vrma") ? AVATAR_FMT_VRMA : AVATAR_FMT_BVH;
}

double *avatar_motion(const avatar_target *av, const double *tgt_motion, int nf)
{
	const int nc = av->a.skel.nchannels, tc = av->ar.tgt.nchannels;
	double *m = calloc((size_t)nf * (size_t)nc + 1, sizeof(double));
	if (!m)
		return NULL;
	for (long f = 0; f < nf; f++)
		rt_avatar_pose(&av->ar, &av->a, tgt_motion + (size_t)f * (size_t)tc,
			       m + (size_t)f * (size_t)nc);
	return m;
}

int avatar_write_bvh(const avatar_target *av, FILE *f, const double *motion, int nf,
		     double frame_time)
{
	return rt_bvh_write(f, &av->a.skel, motion, nf, frame_time) ? -1 : 0;
}

/* ----------------------------------------------------------------- VRMA */

typedef struct bin {
	unsigned char *p;
	size_t n, cap;
} bin;

static int bin_f32(bin *b, double v)
{
	if (b->n + 4 > b->cap) {
		size_t c = b->cap ? 2 * b->cap : 1 << 16;
		unsigned char *q = realloc(b->p, c);
		if (!q)
			return -1;
		b->p = q;
		b->cap = c;
	}
	float x = (float)v;
	memcpy(b->p + b->n, &x, 4); /* little-endian hosts only (x86, arm) */
	b->n += 4;
	return 0;
}

static void put32(FILE *f, uint32_t v)
{
	unsigned char c[4] = {(unsigned char)v, (unsigned char)(v >> 8), (unsigned char)(v >> 16),
			      (unsigned char)(v >> 24)};
	fwrite(c, 1, 4, f);
}

/* VRMA is in VRM 1.0's frame (+Z forward); an avatar facing -Z (VRM 0.x)
 * has its motion turned half a turn about Y. */
static void v_conv(int half, const double in[3], double out[3])
{
	out[0] = half ? -in[0] : in[0];
	out[1] = in[1];
	out[2] = half ? -in[2] : in[2];
}

int avatar_write_vrma(const avatar_target *av, FILE *f, const double *motion, int nf,
		      double frame_time)
{
	const rt_skeleton *s = &av->a.skel;
	const int nj = s->njoints, nc = s->nchannels;
	const int half = av->a.forward < 0; /* VRM 0.x, or a glTF facing -Z */
	bin b = {0};
	int rc = 0;
	/* layout: times, then per joint nf rotations, then hips translations */
	for (int i = 0; i < nf && !rc; i++)
		rc = bin_f32(&b, i * frame_time);
	for (int j = 0; j < nj && !rc; j++)
		for (int i = 0; i < nf && !rc; i++) {
			double t[3], q[4];
			rt_joint_local(&s->joints[j], motion + (size_t)i * (size_t)nc, t, q);
			if (half) { /* R q R^-1 for R = half a turn about Y */
				q[1] = -q[1];
				q[3] = -q[3];
			}
			rc = bin_f32(&b, q[1]) || bin_f32(&b, q[2]) || bin_f32(&b, q[3]) ||
			     bin_f32(&b, q[0]);
		}
	double lo[3] = {1e300, 1e300, 1e300}, hi[3] = {-1e300, -1e300, -1e300};
	for (int i = 0; i < nf && !rc; i++) {
		double t[3], q[4], v[3];
		rt_joint_local(&s->joints[0], motion + (size_t)i * (size_t)nc, t, q);
		v_conv(half, t, v);
		for (int k = 0; k < 3 && !rc; k++) {
			rc = bin_f32(&b, v[k]);
			lo[k] = fmin(lo[k], (float)v[k]);
			hi[k] = fmax(hi[k], (float)v[k]);
		}
	}
	if (rc) {
		free(b.p);
		return -1;
	}
	char *js = NULL;
	size_t jl = 0;
	FILE *m = open_memstream(&js, &jl);
	if (!m) {
		free(b.p);
		return -1;
	}
	locale_t cloc = newlocale(LC_NUMERIC_MASK, "C", (locale_t)0);
	locale_t old = uselocale(cloc);
	const size_t rot_bytes = (size_t)nf * 16, tr_bytes = (size_t)nf * 12;
	fprintf(m, "{\"asset\":{\"version\":\"2.0\",\"generator\":\"retargetd retarget\"},"
		   "\"extensionsUsed\":[\"VRMC_vrm_animation\"],"
		   "\"extensions\":{\"VRMC_vrm_animation\":{\"specVersion\":\"1.0\",\"humanoid\":{\"humanBones\":{");
	for (int j = 0; j < nj; j++)
		fprintf(m, "%s\"%s\":{\"node\":%d}", j ? "," : "", s->joints[j].name, j);
	fprintf(m, "}}}},\"scene\":0,\"scenes\":[{\"nodes\":[0]}],\"nodes\":[");
	for (int j = 0; j < nj; j++) {
		double o[3];
		v_conv(half, s->joints[j].offset, o);
		fprintf(m, "%s{\"name\":\"%s\",\"translation\":[%.9g,%.9g,%.9g]", j ? "," : "",
			s->joints[j].name, o[0], o[1], o[2]);
		int nch = 0;
		for (int k = 0; k < nj; k++)
			if (s->joints[k].parent == j)
				fprintf(m, "%s%d", nch++ ? "," : ",\"children\":[", k);
		fprintf(m, "%s}", nch ? "]" : "");
	}
	fprintf(m, "],\"buffers\":[{\"byteLength\":%zu}],\"bufferViews\":[", b.n);
	/* view 0: times; 1..nj: rotations; nj+1: translations */
	fprintf(m, "{\"buffer\":0,\"byteOffset\":0,\"byteLength\":%zu}", (size_t)nf * 4);
	for (int j = 0; j < nj; j++)
		fprintf(m, ",{\"buffer\":0,\"byteOffset\":%zu,\"byteLength\":%zu}",
			(size_t)nf * 4 + (size_t)j * rot_bytes, rot_bytes);
	fprintf(m, ",{\"buffer\":0,\"byteOffset\":%zu,\"byteLength\":%zu}],\"accessors\":[",
		(size_t)nf * 4 + (size_t)nj * rot_bytes, tr_bytes);
	fprintf(m, "{\"bufferView\":0,\"componentType\":5126,\"count\":%d,\"type\":\"SCALAR\","
		   "\"min\":[0],\"max\":[%.9g]}",
		nf, (float)((nf - 1) * frame_time) * 1.0);
	for (int j = 0; j < nj; j++)
		fprintf(m, ",{\"bufferView\":%d,\"componentType\":5126,\"count\":%d,\"type\":\"VEC4\"}",
			j + 1, nf);
	fprintf(m, ",{\"bufferView\":%d,\"componentType\":5126,\"count\":%d,\"type\":\"VEC3\","
		   "\"min\":[%.9g,%.9g,%.9g],\"max\":[%.9g,%.9g,%.9g]}],",
		nj + 1, nf, lo[0], lo[1], lo[2], hi[0], hi[1], hi[2]);
	fprintf(m, "\"animations\":[{\"name\":\"retarget\",\"samplers\":[");
	for (int j = 0; j < nj; j++)
		fprintf(m, "%s{\"input\":0,\"output\":%d,\"interpolation\":\"LINEAR\"}", j ? "," : "",
			j + 1);
	fprintf(m, ",{\"input\":0,\"output\":%d,\"interpolation\":\"LINEAR\"}],\"channels\":[",
		nj + 1);
	for (int j = 0; j < nj; j++)
		fprintf(m, "%s{\"sampler\":%d,\"target\":{\"node\":%d,\"path\":\"rotation\"}}",
			j ? "," : "", j, j);
	fprintf(m, ",{\"sampler\":%d,\"target\":{\"node\":0,\"path\":\"translation\"}}]}]}", nj);
	uselocale(old);
	freelocale(cloc);
	if (fclose(m)) {
		free(js);
		free(b.p);
		return -1;
	}
	size_t jpad = (4 - jl % 4) % 4, bpad = (4 - b.n % 4) % 4;
	size_t total = 12 + 8 + jl + jpad + 8 + b.n + bpad;
	put32(f, 0x46546C67u);
	put32(f, 2);
	put32(f, (uint32_t)total);
	put32(f, (uint32_t)(jl + jpad));
	put32(f, 0x4E4F534Au);
	fwrite(js, 1, jl, f);
	for (size_t i = 0; i < jpad; i++)
		fputc(' ', f);
	put32(f, (uint32_t)(b.n + bpad));
	put32(f, 0x004E4942u);
	fwrite(b.p, 1, b.n, f);
	for (size_t i = 0; i < bpad; i++)
		fputc(0, f);
	free(js);
	free(b.p);
	return ferror(f) ? -1 : 0;
}

/* -------------------------------------------------------------- quality */

static const int feet[] = {RT_HB_LEFT_FOOT, RT_HB_LEFT_TOES, RT_HB_RIGHT_FOOT, RT_HB_RIGHT_TOES};

/* on[f] = 1 where the source's lowest foot joint is within 1 cm (in its
 * units, through the avatar's scale) of its lowest over the take. */
static unsigned char *contact_frames(const avatar_target *av, const rt_skeleton *src,
				     const double *src_motion, int nf)
{
	unsigned char *on = calloc((size_t)(nf ? nf : 1), 1);
	double *low = malloc(sizeof(double) * (size_t)(nf ? nf : 1));
	if (!on || !low) {
		free(on);
		free(low);
		return NULL;
	}
	double sp[RT_MAX_JOINTS][3], floor = 1e300;
	for (int f = 0; f < nf; f++) {
		rt_skel_fk(src, src_motion + (size_t)f * (size_t)src->nchannels, sp, NULL, NULL);
		low[f] = 1e300;
		for (int k = 0; k < 4; k++)
			if (av->hm.joint[feet[k]] >= 0)
				low[f] = fmin(low[f], sp[av->hm.joint[feet[k]]][1]);
		floor = fmin(floor, low[f]);
	}
	const double tol = 0.01 / av->ar.leg_ratio;
	for (int f = 0; f < nf; f++)
		on[f] = low[f] <= floor + tol;
	free(low);
	return on;
}

/* Height of the avatar's lowest foot joint above its rest height. */
static double foot_height(const avatar_target *av, const double (*pos)[3])
{
	double a_floor = 1e300, low = 1e300;
	for (int k = 0; k < 4; k++) {
		int j = av->a.joint_of[feet[k]];
		if (j < 0)
			continue;
		a_floor = fmin(a_floor, av->a.rest[feet[k]][1]);
		low = fmin(low, pos[j][1]);
	}
	return low - a_floor;
}

double avatar_floor(const avatar_target *av, const rt_skeleton *src, const double *src_motion,
		    double *motion, int nf)
{
	const rt_skeleton *s = &av->a.skel;
	unsigned char *on = contact_frames(av, src, src_motion, nf);
	if (!on)
		return 0;
	double pos[RT_MAX_JOINTS][3], sum = 0;
	long n = 0;
	for (int f = 0; f < nf; f++) {
		if (!on[f])
			continue;
		rt_skel_fk(s, motion + (size_t)f * (size_t)s->nchannels, pos, NULL, NULL);
		sum += foot_height(av, (const double(*)[3])pos);
		n++;
	}
	free(on);
	double shift = n ? -sum / (double)n : 0;
	const rt_joint *R = &s->joints[0];
	for (int c = 0; c < R->nchan; c++)
		if (R->chan[c] == RT_CH_YPOS)
			for (int f = 0; f < nf; f++)
				motion[(size_t)f * (size_t)s->nchannels + (size_t)(R->chan_base + c)] +=
					shift;
	return shift;
}

/* Bend of b off the line a-c, relative to the shorter bone (rt_pose.c's
 * hinge test). */
static double bend(const double a[3], const double b[3], const double c[3], double e[3])
{
	double ac[3], ab[3], bc[3];
	rt_v3sub(ac, c, a);
	rt_v3sub(ab, b, a);
	rt_v3sub(bc, c, b);
	double l = rt_v3norm(ac), s = fmin(rt_v3norm(ab), rt_v3norm(bc));
	if (l <= 1e-9 * s || s <= 0) {
		rt_v3set(e, 0, 0, 0);
		return 0;
	}
	rt_v3scale(ac, ac, 1.0 / l);
	rt_v3axpy(e, ab, -rt_v3dot(ab, ac), ac);
	return rt_v3norm(e) / s;
}

static int limbs_mirrored(const avatar_target *av, const double (*sp)[3], const double (*ap)[3])
{
	static const int limb[4][3] = {
		{RT_HB_LEFT_UPPER_ARM, RT_HB_LEFT_LOWER_ARM, RT_HB_LEFT_HAND},
		{RT_HB_RIGHT_UPPER_ARM, RT_HB_RIGHT_LOWER_ARM, RT_HB_RIGHT_HAND},
		{RT_HB_LEFT_UPPER_LEG, RT_HB_LEFT_LOWER_LEG, RT_HB_LEFT_FOOT},
		{RT_HB_RIGHT_UPPER_LEG, RT_HB_RIGHT_LOWER_LEG, RT_HB_RIGHT_FOOT},
	};
	for (int l = 0; l < 4; l++) {
		const double *s3[3], *a3[3];
		int ok = 1;
		for (int k = 0; k < 3 && ok; k++) {
			int sj = av->hm.joint[limb[l][k]], aj = av->a.joint_of[limb[l][k]];
			ok = sj >= 0 && aj >= 0;
			if (ok) {
				s3[k] = sp[sj];
				a3[k] = ap[aj];
			}
		}
		if (!ok)
			continue;
		double es[3], ea[3];
		if (bend(s3[0], s3[1], s3[2], es) < 0.25 || bend(a3[0], a3[1], a3[2], ea) < 0.25)
			continue;
		if (rt_v3dot(es, ea) < -0.5 * rt_v3norm(es) * rt_v3norm(ea))
			return 1;
	}
	return 0;
}

void avatar_measure(const avatar_target *av, const rt_skeleton *src, const double *src_motion,
		    const double *motion, int nf, avatar_quality *q)
{
	const rt_skeleton *s = &av->a.skel;
	memset(q, 0, sizeof *q);
	unsigned char *on = contact_frames(av, src, src_motion, nf);
	if (!on)
		return;
	double pos[RT_MAX_JOINTS][3], sp[RT_MAX_JOINTS][3], sum = 0;
	for (int f = 0; f < nf; f++) {
		rt_skel_fk(s, motion + (size_t)f * (size_t)s->nchannels, pos, NULL, NULL);
		rt_skel_fk(src, src_motion + (size_t)f * (size_t)src->nchannels, sp, NULL, NULL);
		q->mirrored_frames +=
			limbs_mirrored(av, (const double(*)[3])sp, (const double(*)[3])pos);
		for (int j = 0; j < s->njoints; j++) {
			int p = s->joints[j].parent;
			if (p < 0)
				continue;
			double e = fabs(rt_v3dist(pos[j], pos[p]) - rt_v3norm(s->joints[j].offset));
			q->bone_err_max = fmax(q->bone_err_max, e);
		}
		if (!on[f])
			continue;
		double h = foot_height(av, (const double(*)[3])pos);
		sum += h;
		if (fabs(h) > fabs(q->foot_max))
			q->foot_max = h;
		q->foot_frames++;
	}
	q->foot_mean = q->foot_frames ? sum / (double)q->foot_frames : 0;
	free(on);
}
