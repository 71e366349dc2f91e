#include "rt_rig.h"

#include <ctype.h>
#include <errno.h>
#include <fnmatch.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "rt_math.h"
#include "rt_solver.h"

/* ------------------------------------------------------------------ maps */

int rt_namemap_load(const char *path, rt_namemap *m, rt_err *err)
{
	FILE *f = fopen(path, "r");
	if (!f)
		return rt_err_set(err, RT_ERR_IO, "%s: cannot open map file: %s",
				  path, strerror(errno));
	memset(m, 0, sizeof *m);
	char line[1024];
	int ln = 0, rc = 0;
	while (fgets(line, sizeof line, f)) {
		ln++;
		size_t len = strlen(line);
		if (len == sizeof line - 1 && line[len - 1] != '\n') {
			rc = rt_err_set(err, RT_ERR_PARSE, "%s:%d: line too long",
					path, ln);
			break;
		}
		char *hash = strchr(line, '#');
		if (hash)
			*hash = 0;
		for (char *c = line; *c; c++)
			if (*c == '=' || *c == '\r' || *c == '\n' || *c == '\t')
				*c = ' ';
		char a[RT_NAME_LEN + 1], b[RT_NAME_LEN + 1], extra[2];
		int k = sscanf(line, "%64s %64s %1s", a, b, extra);
		if (k <= 0)
			continue;
		if (k != 2) {
			rc = rt_err_set(err, RT_ERR_PARSE,
					"%s:%d: expected 'SOURCE TARGET', got %s",
					path, ln,
					k == 1 ? "one name" : "more than two names");
			break;
		}
		if (strlen(a) >= RT_NAME_LEN || strlen(b) >= RT_NAME_LEN) {
			rc = rt_err_set(err, RT_ERR_PARSE,
					"%s:%d: joint name longer than %d characters",
					path, ln, RT_NAME_LEN - 1);
			break;
		}
		if (m->n >= RT_MAP_MAX) {
			rc = rt_err_set(err, RT_ERR_LIMIT,
					"%s:%d: more than %d map entries", path, ln,
					RT_MAP_MAX);
			break;
		}
		for (int i = 0; i < m->n; i++)
			if (!strcmp(m->tgt[i], b)) {
				rc = rt_err_set(err, RT_ERR_PARSE,
						"%s:%d: target joint '%s' mapped twice",
						path, ln, b);
				goto out;
			}
		strcpy(m->src[m->n], a);
		strcpy(m->tgt[m->n], b);
		m->n++;
	}
	if (!rc && ferror(f))
		rc = rt_err_set(err, RT_ERR_IO, "%s: read error", path);
	if (!rc && m->n == 0)
		rc = rt_err_set(err, RT_ERR_PARSE, "%s: map file has no entries",
				path);
out:
	fclose(f);
	return rc;
}

/* ----------------------------------------------------------------- scale */

int rt_skel_scale(rt_skeleton *s, const char *pattern, double factor,
		  rt_err *err)
{
	if (!isfinite(factor) || factor <= 0)
		return rt_err_set(err, RT_ERR_INVALID,
				  "--scale %s=%g: the factor must be a positive number",
				  pattern, factor);
	int matched = 0;
	for (int j = 0; j < s->njoints; j++) {
		if (fnmatch(pattern, s->joints[j].name, 0) != 0)
			continue;
		matched++;
		for (int k = j + 1; k < s->njoints; k++)
			if (s->joints[k].parent == j)
				rt_v3scale(s->joints[k].offset, s->joints[k].offset,
					   factor);
		if (s->joints[j].has_end)
			rt_v3scale(s->joints[j].end_offset, s->joints[j].end_offset,
				   factor);
	}
	if (!matched)
		return rt_err_set(err, RT_ERR_INVALID,
				  "--scale %s: no joint matches '%s'", pattern,
				  pattern);
	return matched;
}

int rt_skel_scale_arg(rt_skeleton *s, const char *arg, rt_err *err)
{
	const char *eq = strrchr(arg, '=');
	if (!eq || eq == arg || !eq[1])
		return rt_err_set(err, RT_ERR_INVALID,
				  "--scale '%s': expected NAME=FACTOR", arg);
	char name[RT_NAME_LEN * 2];
	size_t n = (size_t)(eq - arg);
	if (n >= sizeof name)
		return rt_err_set(err, RT_ERR_INVALID, "--scale '%s': name too long",
				  arg);
	memcpy(name, arg, n);
	name[n] = 0;
	char *end;
	errno = 0;
	double f = strtod(eq + 1, &end);
	if (*end || errno || !isfinite(f) || end == eq + 1)
		return rt_err_set(err, RT_ERR_INVALID,
				  "--scale '%s': '%s' is not a number", arg, eq + 1);
	return rt_skel_scale(s, name, f, err);
}

/* -------------------------------------------------------------- matching */

int rt_match_joints(const rt_skeleton *src, const rt_skeleton *tgt,
		    const rt_namemap *m, const char *tgt_name,
		    int map[RT_MAX_JOINTS], rt_err *err)
{
	if (src->njoints != tgt->njoints)
		return rt_err_set(err, RT_ERR_MISMATCH,
				  "%s: target has %d joints, source has %d%s",
				  tgt_name, tgt->njoints, src->njoints,
				  m ? "" : " (give a --map for a different tree)");
	int used[RT_MAX_JOINTS] = {0};
	for (int j = 0; j < tgt->njoints; j++) {
		const char *tn = tgt->joints[j].name, *sn = tn;
		if (m)
			for (int i = 0; i < m->n; i++)
				if (!strcmp(m->tgt[i], tn)) {
					sn = m->src[i];
					break;
				}
		int s = rt_skel_find(src, sn);
		if (s < 0) {
			if (sn != tn)
				return rt_err_set(err, RT_ERR_MISMATCH,
						  "%s: target joint '%s' is mapped to '%s', which the source does not have",
						  tgt_name, tn, sn);
			return rt_err_set(err, RT_ERR_MISMATCH,
					  "%s: target joint '%s' has no source joint of that name%s",
					  tgt_name, tn,
					  m ? " and is not in the map"
					    : "; give --map MAP to pair joints whose names differ");
		}
		if (used[s])
			return rt_err_set(err, RT_ERR_MISMATCH,
					  "%s: source joint '%s' is matched twice", tgt_name,
					  sn);
		used[s] = 1;
		map[j] = s;
	}
	for (int j = 0; j < tgt->njoints; j++) {
		int tp = tgt->joints[j].parent, sp = src->joints[map[j]].parent;
		if ((tp < 0) != (sp < 0) || (tp >= 0 && map[tp] != sp))
			return rt_err_set(err, RT_ERR_MISMATCH,
					  "%s: joint '%s' hangs from '%s' on the target but its source joint '%s' hangs from '%s'",
					  tgt_name, tgt->joints[j].name,
					  tp >= 0 ? tgt->joints[tp].name : "(root)",
					  src->joints[map[j]].name,
					  sp >= 0 ? src->joints[sp].name : "(root)");
		if (tgt->joints[j].has_end != src->joints[map[j]].has_end)
			return rt_err_set(err, RT_ERR_MISMATCH,
					  "%s: joint '%s' has an End Site on one skeleton only",
					  tgt_name, tgt->joints[j].name);
	}
	return 0;
}

/* ------------------------------------------------------------------- rig */

/* Bone weight boost. With the paper's weights (eq. 6) a bone has omega = 1
 * but shares its two points with ~2n other pairs; when the denormalised
 * EDM is not exactly Euclidean (any change of proportions makes it so) the
 * residual spreads over the bones too and leaves them off by several
 * percent (measured on the shared takes with forearms 35% longer: mean
 * 1-3%, max 19-39% for omega = 1). Bones are the one thing we know
 * exactly, so every bone pair gets RT_BONE_WEIGHT times its weight: they
 * behave as near-constraints (mean error below 0.1% on the body, see README
 * "Bone lengths") while the problem stays smooth; the Laplacian
 * preconditioner absorbs the stiffness this adds. The output's bone
 * lengths are exact in any case: it is built by forward kinematics. */
#ifndef RT_BONE_WEIGHT
#define RT_BONE_WEIGHT 100.0
#endif

#define RT_LIMB_MIN 0.05

static double len_eps(const rt_skeleton *s)
{
	double m = 0;
	for (int j = 0; j < s->njoints; j++) {
		m = fmax(m, rt_v3norm(s->joints[j].offset));
		if (s->joints[j].has_end)
			m = fmax(m, rt_v3norm(s->joints[j].end_offset));
	}
	return 1e-6 * (m > 0 ? m : 1);
}

static int is_dummy_root(const rt_skeleton *s)
{
	if (s->njoints < 2 || s->joints[0].has_end)
		return 0;
	int nchild = 0, child = -1;
	for (int j = 1; j < s->njoints; j++)
		if (s->joints[j].parent == 0) {
			nchild++;
			child = j;
		}
	return nchild == 1 && rt_joint_has_pos(&s->joints[child]);
}

/* The unbranched chain below point c (c and its single-child
 * descendants, down to a leaf or a branching point, which is included):
 * its length in points. */
static int chain_len(const rt_rig *rig, int c)
{
	int len = 1;
	for (int q = c; rig->pt_nchild[q] == 1; len++) {
		int next = -1;
		for (int t = q + 1; t < rig->np; t++)
			if (rig->pt_parent[t] == q) {
				next = t;
				break;
			}
		q = next;
	}
	return len;
}

/* the branching point (or the root) a chain hangs from: the nearest
 * ancestor of p with more than one child */
static int chain_top(const rt_rig *rig, int p)
{
	int q = rig->pt_parent[p];
	while (q > 0 && rig->pt_nchild[q] == 1)
		q = rig->pt_parent[q];
	return q;
}

/* The chain start (the child of the branching point) that p is on. */
static int chain_start(const rt_rig *rig, int p)
{
	int top = chain_top(rig, p);
	while (p >= 0 && rig->pt_parent[p] != top)
		p = rig->pt_parent[p];
	return p;
}

static void find_limbs(rt_rig *rig)
{
	rig->nlimbs = 0;
	for (int c = 1; c < rig->np; c++) {
		int top = rig->pt_parent[c];
		if (top < 0 || rig->pt_nchild[top] < 2)
			continue; /* not the start of a chain */
		int len = chain_len(rig, c), twin = 0;
		for (int o = 1; o < rig->np; o++)
			if (o != c && rig->pt_parent[o] == top && chain_len(rig, o) == len)
				twin = 1;
		if (!twin)
			continue;
		int best = -1;
		double bl = 0;
		for (int h = 0; h < rig->nhinges; h++) {
			int a = rig->hinge[h][0], b = rig->hinge[h][1], e = rig->hinge[h][2];
			if (a == top || chain_start(rig, b) != c)
				continue;
			double m = fmin(rig->pt_len_tgt[b], rig->pt_len_tgt[e]);
			if (m > bl) {
				bl = m;
				best = h;
			}
		}
		if (best >= 0)
			rig->limb[rig->nlimbs++] = best;
	}
}

int rt_rig_build(rt_rig *rig, const rt_skeleton *src, const rt_skeleton *tgt,
		 const int map[RT_MAX_JOINTS], rt_err *err)
{
	memset(rig, 0, sizeof *rig);
	rig->src = *src;
	rig->tgt = *tgt;
	memcpy(rig->map, map, sizeof(int) * RT_MAX_JOINTS);
	rig->bone_weight = RT_BONE_WEIGHT;
	const rt_skeleton *t = &rig->tgt;
	rig->dummy_root = is_dummy_root(t) && is_dummy_root(src);
	rig->root = rig->dummy_root ? 1 : 0;
	double eps_t = len_eps(t);

	/* Points, in BVH (tree) order. */
	int np = 0;
	for (int j = 0; j < t->njoints; j++) {
		const rt_joint *J = &t->joints[j];
		rig->joint_pt[j] = -1;
		if (rig->dummy_root && j == 0)
			continue;
		if (j != rig->root && J->parent >= 0 &&
		    rt_v3norm(J->offset) <= eps_t) {
			rig->joint_pt[j] = rig->joint_pt[J->parent];
		} else {
			rig->pt_joint[np] = j;
			rig->pt_end[np] = 0;
			rig->pt_parent[np] =
				j == rig->root ? -1 : rig->joint_pt[J->parent];
			rig->joint_pt[j] = np++;
		}
		if (J->has_end && rt_v3norm(J->end_offset) > eps_t) {
			rig->pt_joint[np] = j;
			rig->pt_end[np] = 1;
			rig->pt_parent[np] = rig->joint_pt[j];
			np++;
		}
	}
	if (np < 2)
		return rt_err_set(err, RT_ERR_INVALID,
				  "skeleton has fewer than 2 distinct points");
	rig->np = np;

	/* Edge lengths: target and source, summed over merged joints. */
	for (int p = 0; p < np; p++) {
		rig->pt_nchild[p] = 0;
		rig->pt_len_tgt[p] = rig->pt_len_src[p] = 0;
	}
	for (int p = 0; p < np; p++) {
		if (rig->pt_parent[p] < 0)
			continue;
		rig->pt_nchild[rig->pt_parent[p]]++;
		int j = rig->pt_joint[p];
		if (rig->pt_end[p]) {
			rig->pt_len_tgt[p] = rt_v3norm(t->joints[j].end_offset);
			rig->pt_len_src[p] =
				rt_v3norm(src->joints[map[j]].end_offset);
			continue;
		}
		/* walk up through merged joints to the parent point's joint;
		 * the target lengths are 0 there, the source ones may not be */
		int top = rig->pt_joint[rig->pt_parent[p]];
		double lt = 0, ls = 0;
		for (int k = j; k != top && k >= 0; k = t->joints[k].parent) {
			lt += rt_v3norm(t->joints[k].offset);
			ls += rt_v3norm(src->joints[map[k]].offset);
		}
		rig->pt_len_tgt[p] = lt;
		rig->pt_len_src[p] = ls;
	}

	/* Root distances and depths for tau via the lowest common ancestor. */
	double cum_t[RT_MAX_POINTS], cum_s[RT_MAX_POINTS];
	int depth[RT_MAX_POINTS];
	for (int p = 0; p < np; p++) {
		int q = rig->pt_parent[p];
		cum_t[p] = q < 0 ? 0 : cum_t[q] + rig->pt_len_tgt[p];
		cum_s[p] = q < 0 ? 0 : cum_s[q] + rig->pt_len_src[p];
		depth[p] = q < 0 ? 0 : depth[q] + 1;
	}

	int npairs = rt_npairs(np);
	rig->npairs = npairs;
	rig->tau_src = calloc((size_t)npairs, sizeof(float));
	rig->tau_tgt = calloc((size_t)npairs, sizeof(float));
	rig->ratio = calloc((size_t)npairs, sizeof(double));
	rig->fixed = calloc((size_t)npairs, sizeof(double));
	rig->omega = calloc((size_t)npairs, sizeof(double));
	rig->w = calloc((size_t)npairs, sizeof(double));
	rig->path_pts = calloc((size_t)npairs, 1);
	if (!rig->tau_src || !rig->tau_tgt || !rig->ratio || !rig->fixed ||
	    !rig->omega || !rig->w || !rig->path_pts) {
		rt_rig_free(rig);
		return rt_err_set(err, RT_ERR_NOMEM, "out of memory building rig");
	}

	double eps_s = len_eps(src);
	int pmax = 2;
	for (int u = 0; u < np; u++)
		for (int v = u + 1; v < np; v++) {
			int a = u, b = v;
			while (depth[a] > depth[b])
				a = rig->pt_parent[a];
			while (depth[b] > depth[a])
				b = rig->pt_parent[b];
			while (a != b) {
				a = rig->pt_parent[a];
				b = rig->pt_parent[b];
			}
			int k = rt_pair_index(np, u, v);
			int pts = depth[u] + depth[v] - 2 * depth[a] + 1;
			rig->path_pts[k] = (unsigned char)(pts > 255 ? 255 : pts);
			rig->tau_tgt[k] = (float)(cum_t[u] + cum_t[v] - 2 * cum_t[a]);
			rig->tau_src[k] = (float)(cum_s[u] + cum_s[v] - 2 * cum_s[a]);
			if (pts > pmax)
				pmax = pts;
		}
	rig->pmax = pmax;

	double total = 0;
	for (int u = 0; u < np; u++)
		for (int v = u + 1; v < np; v++) {
			int k = rt_pair_index(np, u, v);
			int bone = rig->path_pts[k] == 2;
			double ts = rig->tau_src[k], tt = rig->tau_tgt[k];
			double om = (double)(pmax - rig->path_pts[k] + 2) / pmax;
			rig->omega[k] = om;
			if (ts > eps_s) {
				rig->ratio[k] = tt / ts;
			} else if (bone) {
				/* source bone of length 0: keep the target's */
				rig->fixed[k] = tt;
			} else {
				/* no normalised distance exists: no weight */
				om = 0;
				rig->omega[k] = 0;
			}
			rig->w[k] = bone ? om * rig->bone_weight : om;
			total += rig->w[k];
		}
	(void)total;

	/* Hinges: limb joints. Both bones must be at least RT_LIMB_MIN of the
	 * longest chain: elbows, knees, shoulders, the neck, but not finger
	 * joints, whose few-millimetre bend directions are not a limb flip
	 * and are dominated by the hand's orientation. */
	double longest = 0;
	for (int k = 0; k < npairs; k++)
		longest = fmax(longest, rig->tau_tgt[k]);
	for (int b = 0; b < np; b++) {
		if (rig->pt_parent[b] < 0 || rig->pt_nchild[b] != 1)
			continue;
		int c = -1;
		for (int q = b + 1; q < np; q++)
			if (rig->pt_parent[q] == b) {
				c = q;
				break;
			}
		if (rig->pt_len_tgt[b] < RT_LIMB_MIN * longest ||
		    rig->pt_len_tgt[c] < RT_LIMB_MIN * longest)
			continue;
		rig->hinge[rig->nhinges][0] = rig->pt_parent[b];
		rig->hinge[rig->nhinges][1] = b;
		rig->hinge[rig->nhinges][2] = c;
		rig->nhinges++;
	}

	find_limbs(rig);

	/* Default leg ratio and body size: the longest chains. */
	double mt = 0, ms = 0;
	for (int k = 0; k < npairs; k++)
		if (rig->tau_tgt[k] > mt) {
			mt = rig->tau_tgt[k];
			ms = rig->tau_src[k];
		}
	rig->height_tgt = mt;
	rig->leg_ratio = ms > 0 ? mt / ms : 1.0;
	rig->leg_leaf[0] = rig->leg_leaf[1] = -1;
	return 0;
}

void rt_rig_free(rt_rig *rig)
{
	free(rig->tau_src);
	free(rig->tau_tgt);
	free(rig->ratio);
	free(rig->fixed);
	free(rig->omega);
	free(rig->w);
	free(rig->path_pts);
	rig->tau_src = rig->tau_tgt = NULL;
	rig->ratio = rig->fixed = rig->omega = rig->w = NULL;
	rig->path_pts = NULL;
}

static void points_from(const rt_rig *rig, int use_map, const double (*pos)[3],
			const double (*end)[3], double (*p)[3])
{
	for (int q = 0; q < rig->np; q++) {
		int j = rig->pt_joint[q];
		if (use_map)
			j = rig->map[j];
		rt_v3copy(p[q], rig->pt_end[q] ? end[j] : pos[j]);
	}
}

void rt_rig_src_points(const rt_rig *rig, const double (*pos)[3],
		       const double (*end)[3], double (*p)[3])
{
	points_from(rig, 1, pos, end, p);
}

void rt_rig_tgt_points(const rt_rig *rig, const double (*pos)[3],
		       const double (*end)[3], double (*p)[3])
{
	points_from(rig, 0, pos, end, p);
}

void rt_rig_set_reference(rt_rig *rig, const double (*src_pts)[3])
{
	int root = 0; /* point 0 is the root point */
	int best[2] = {-1, -1};
	for (int p = 0; p < rig->np; p++) {
		if (rig->pt_nchild[p] != 0 || p == root)
			continue;
		if (best[0] < 0 || src_pts[p][1] < src_pts[best[0]][1]) {
			best[1] = best[0];
			best[0] = p;
		} else if (best[1] < 0 || src_pts[p][1] < src_pts[best[1]][1]) {
			best[1] = p;
		}
	}
	double lt = 0, ls = 0;
	for (int i = 0; i < 2; i++) {
		if (best[i] < 0)
			continue;
		int k = rt_pair_index(rig->np, root, best[i]);
		lt += rig->tau_tgt[k];
		ls += rig->tau_src[k];
	}
	rig->leg_leaf[0] = best[0];
	rig->leg_leaf[1] = best[1];
	if (ls > 0 && lt > 0)
		rig->leg_ratio = lt / ls;
}

void rt_rig_target_distances(const rt_rig *rig, const double (*p)[3],
			     double *d)
{
	const int n = rig->np;
	for (int u = 0, k = 0; u < n; u++)
		for (int v = u + 1; v < n; v++, k++)
			d[k] = rig->ratio[k] * rt_v3dist(p[u], p[v]) +
			       rig->fixed[k];
}
