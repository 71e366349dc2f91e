/* retarget-bench: recording the per-frame problems from the real
 * retargeter, the synthetic 128-joint take, and the reference solutions.
 *
 * Recording. The retargeter builds each frame's problem inside
 * rt_retarget_frame (distances, contact weights, predicted warm start,
 * anchor) and hands it straight to its solver. Rather than re-deriving that
 * pipeline here (it would drift from the library the moment someone edits
 * it), the bench binary is linked with -Wl,--wrap=rt_solver_solve and
 * --wrap=rt_solver_set_anchor: the library's own calls go through the
 * __wrap_ functions below, which copy exactly what the solver was given and
 * then call the real function. The library is not changed, and outside a
 * recording the wrappers are a single branch.
 *
 * A frame whose limbs were repaired is solved a second time by the
 * retargeter; only the first solve of each frame is the frame's problem
 * (the repair re-solve is counted, not recorded).
 */
#ifndef _GNU_SOURCE
#define _GNU_SOURCE 1 /* open_memstream, M_PI */
#endif
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "bench.h"
#include "rt_bvh.h"
#include "rt_math.h"
#include "rt_retarget.h"

/* ------------------------------------------------------------ the wrap */

int __real_rt_solver_solve(rt_solver *s, const double *d, double (*x)[3],
			   int max_iters, double gtol, int64_t deadline_ns,
			   rt_solve_info *info);
int __wrap_rt_solver_solve(rt_solver *s, const double *d, double (*x)[3],
			   int max_iters, double gtol, int64_t deadline_ns,
			   rt_solve_info *info);
void __real_rt_solver_set_anchor(rt_solver *s, const double (*a)[3], double mu);
void __wrap_rt_solver_set_anchor(rt_solver *s, const double (*a)[3], double mu);

static struct recorder {
	int active;	 /* inside rt_retarget_frame of a frame we keep */
	int taken;	 /* its first solve has been recorded */
	bench_take *t;
	int slot;	 /* problem index being recorded */
	double *anchor;	 /* copy of the last anchor set (np x 3) */
	double anchor_mu;
} rec;

void __wrap_rt_solver_set_anchor(rt_solver *s, const double (*a)[3], double mu)
{
	if (rec.active) {
		rec.anchor_mu = a && mu > 0 ? mu : 0;
		if (rec.anchor_mu > 0)
			memcpy(rec.anchor, a, sizeof(double[3]) * (size_t)rec.t->np);
	}
	__real_rt_solver_set_anchor(s, a, mu);
}

int __wrap_rt_solver_solve(rt_solver *s, const double *d, double (*x)[3],
			   int max_iters, double gtol, int64_t deadline_ns,
			   rt_solve_info *info)
{
	if (!rec.active)
		return __real_rt_solver_solve(s, d, x, max_iters, gtol, deadline_ns, info);
	if (rec.taken) {
		rec.t->resolves++;
		return __real_rt_solver_solve(s, d, x, max_iters, gtol, deadline_ns, info);
	}
	bench_take *t = rec.t;
	const int f = rec.slot, np = t->np, npairs = t->npairs;
	memcpy(t->d + (size_t)f * npairs, d, sizeof(double) * (size_t)npairs);
	memcpy(t->w + (size_t)f * npairs, s->w, sizeof(double) * (size_t)npairs);
	memcpy(t->start + (size_t)f * 3 * np, x, sizeof(double[3]) * (size_t)np);
	t->mu[f] = s->mu;
	t->prod_lambda[f] = s->lambda;
	t->prod_cap[f] = max_iters;
	t->prod_gtol[f] = gtol;
	if (s->mu > 0)
		memcpy(t->anchor + (size_t)f * 3 * np, rec.anchor,
		       sizeof(double[3]) * (size_t)np);
	else
		memcpy(t->anchor + (size_t)f * 3 * np, x, sizeof(double[3]) * (size_t)np);
	rec.taken = 1;

	rt_solve_info local;
	if (!info)
		info = &local;
	int64_t t0 = rt_now_ns();
	int rc = __real_rt_solver_solve(s, d, x, max_iters, gtol, deadline_ns, info);
	t->prod_us[f] = (double)(rt_now_ns() - t0) / 1e3;
	t->prod_iters[f] = info->iterations;
	t->prod_obj[f] = rc ? NAN : bench_objective_value(t, f, OBJ_ANCHORED,
							  (const double(*)[3])x);
	return rc;
}

/* ------------------------------------------------------------ objective */

double bench_objective_value(const bench_take *t, int f, bench_objective obj,
			     const double (*x)[3])
{
	double v = rt_stress(t->np, take_w(t, f), take_d(t, f), x, NULL);
	if (obj == OBJ_ANCHORED && t->mu[f] > 0) {
		const double (*a)[3] = take_anchor(t, f);
		double s = 0;
		for (int u = 0; u < t->np; u++)
			for (int i = 0; i < 3; i++)
				s += (x[u][i] - a[u][i]) * (x[u][i] - a[u][i]);
		v += t->mu[f] * s;
	}
	return v;
}

/* ------------------------------------------------------------ recording */

void bench_take_free(bench_take *t)
{
	free(t->d);
	free(t->w);
	free(t->start);
	free(t->anchor);
	free(t->mu);
	free(t->src_frame);
	for (int o = 0; o < OBJ_COUNT; o++)
		free(t->ref[o]);
	free(t->prod_obj);
	free(t->prod_us);
	free(t->prod_iters);
	free(t->prod_lambda);
	free(t->prod_cap);
	free(t->prod_gtol);
	memset(t, 0, sizeof *t);
}

static int take_alloc(bench_take *t, int nframes, rt_err *err)
{
	const size_t nf = (size_t)nframes, pairs = (size_t)t->npairs, pts = (size_t)t->np;
	t->nframes = nframes;
	t->d = malloc(nf * pairs * sizeof(double));
	t->w = malloc(nf * pairs * sizeof(double));
	t->start = malloc(nf * pts * 3 * sizeof(double));
	t->anchor = malloc(nf * pts * 3 * sizeof(double));
	t->mu = calloc(nf, sizeof(double));
	t->src_frame = calloc(nf, sizeof(int));
	for (int o = 0; o < OBJ_COUNT; o++)
		t->ref[o] = calloc(nf, sizeof(double));
	t->prod_obj = calloc(nf, sizeof(double));
	t->prod_us = calloc(nf, sizeof(double));
	t->prod_iters = calloc(nf, sizeof(int));
	t->prod_lambda = calloc(nf, sizeof(double));
	t->prod_cap = calloc(nf, sizeof(int));
	t->prod_gtol = calloc(nf, sizeof(double));
	if (!t->prod_lambda || !t->prod_cap || !t->prod_gtol ||
	    !t->d || !t->w || !t->start || !t->anchor || !t->mu || !t->src_frame ||
	    !t->ref[0] || !t->ref[1] || !t->prod_obj || !t->prod_us || !t->prod_iters) {
		bench_take_free(t);
		return rt_err_set(err, RT_ERR_NOMEM, "out of memory for %d problems of %d points",
				  nframes, t->np);
	}
	return 0;
}

/* Legs from the average source pose, as the retarget tool does. */
static void set_reference(rt_rig *rig, const rt_bvh *b)
{
	double (*acc)[3] = calloc((size_t)rig->np, sizeof *acc);
	double (*pos)[3] = calloc(RT_MAX_JOINTS, sizeof *pos);
	double (*end)[3] = calloc(RT_MAX_JOINTS, sizeof *end);
	double (*pts)[3] = calloc((size_t)rig->np, sizeof *pts);
	if (acc && pos && end && pts) {
		int used = 0;
		for (int f = 0; f < b->nframes; f += 1 + b->nframes / 200, used++) {
			rt_skel_fk(&b->skel, b->motion + (size_t)f * b->skel.nchannels, pos,
				   NULL, end);
			rt_rig_src_points(rig, (const double(*)[3])pos,
					  (const double(*)[3])end, pts);
			for (int p = 0; p < rig->np; p++)
				rt_v3add(acc[p], acc[p], pts[p]);
		}
		for (int p = 0; p < rig->np; p++)
			rt_v3scale(acc[p], acc[p], 1.0 / used);
		rt_rig_set_reference(rig, (const double(*)[3])acc);
	}
	free(acc);
	free(pos);
	free(end);
	free(pts);
}

/* Which take frames become problems. */
static int choose_frames(int take_frames, const bench_record_opts *o, int *run_to,
			 unsigned char *keep)
{
	int last = take_frames;
	if (o->first_frames > 0 && o->first_frames < last)
		last = o->first_frames;
	*run_to = last;
	int k = o->max_frames > 0 && o->max_frames < last ? o->max_frames : last;
	memset(keep, 0, (size_t)take_frames);
	if (k == last) {
		memset(keep, 1, (size_t)last);
		return last;
	}
	/* k frames evenly spread, frame 0 first (the first-frame problem) */
	int n = 0;
	for (int i = 0; i < k; i++) {
		int f = k > 1 ? (int)((double)i * (last - 1) / (k - 1) + 0.5) : 0;
		if (!keep[f]) {
			keep[f] = 1;
			n++;
		}
	}
	return n;
}

static int record_bvh(bench_take *t, const rt_bvh *b, const bench_record_opts *o,
		      rt_err *err)
{
	static const char *const defaults[] = {"*ForeArm=1.35", "LowerArm_*=1.35"};
	rt_rig *rig = calloc(1, sizeof *rig);
	rt_skeleton *tgt = malloc(sizeof *tgt);
	unsigned char *keep = malloc((size_t)b->nframes + 1);
	double *tgt_frame = NULL;
	int rc = 0, map[RT_MAX_JOINTS];
	rt_retargeter r;
	memset(&r, 0, sizeof r);
	if (!rig || !tgt || !keep) {
		rc = rt_err_set(err, RT_ERR_NOMEM, "out of memory for a rig");
		goto out;
	}
	if (b->nframes < 1) {
		rc = rt_err_set(err, RT_ERR_INVALID, "%s: no frames", t->path);
		goto out;
	}

	/* The target: the source skeleton with forearms 35% longer. The two
	 * naming schemes (CMU/DAZ '*ForeArm', Bandai 'LowerArm_*') are tried
	 * in turn; the first that matches a joint is used. */
	*tgt = b->skel;
	for (int j = 0; j < tgt->njoints; j++)
		map[j] = j;
	if (o->scale) {
		rc = rt_skel_scale_arg(tgt, o->scale, err);
		if (rc < 0)
			goto out;
		snprintf(t->scale, sizeof t->scale, "%s", o->scale);
	} else {
		rc = -1;
		for (size_t i = 0; i < sizeof defaults / sizeof *defaults && rc < 0; i++) {
			rc = rt_skel_scale_arg(tgt, defaults[i], NULL);
			if (rc >= 0)
				snprintf(t->scale, sizeof t->scale, "%s", defaults[i]);
		}
		if (rc < 0) {
			rc = rt_err_set(err, RT_ERR_INVALID,
					"%s: no joint matches '*ForeArm' or 'LowerArm_*' (use --scale)",
					t->path);
			goto out;
		}
	}
	rc = rt_rig_build(rig, &b->skel, tgt, map, err);
	if (rc)
		goto out;
	set_reference(rig, b);

	t->joints = tgt->njoints;
	t->np = rig->np;
	t->npairs = rig->npairs;
	int run_to;
	int kept = choose_frames(b->nframes, o, &run_to, keep);
	t->take_frames = run_to;
	rc = take_alloc(t, kept, err);
	if (rc)
		goto out;
	rec.anchor = malloc(sizeof(double[3]) * (size_t)t->np);
	tgt_frame = calloc((size_t)tgt->nchannels + 1, sizeof(double));
	if (!rec.anchor || !tgt_frame) {
		rc = rt_err_set(err, RT_ERR_NOMEM, "out of memory for a recorder");
		goto out;
	}

	/* The retargeter exactly as deployed, except for the wall-clock
	 * deadline (budget 0): the problems must not depend on timing. */
	rt_retarget_opts ro;
	rt_retarget_opts_default(&ro);
	ro.budget_ms = 0;
	rc = rt_retargeter_init(&r, rig, &ro, err);
	if (rc)
		goto out;
	t->mu_pre = ro.precondition ? ro.temporal : 0;
	t->pre_tol = r.solver.pre_tol;
	t->pre_turn = r.solver.pre_turn;

	rec.t = t;
	int slot = 0;
	for (int f = 0; f < run_to; f++) {
		rec.active = keep[f];
		rec.taken = 0;
		rec.slot = slot;
		rec.anchor_mu = 0;
		rc = rt_retarget_frame(&r, b->motion + (size_t)f * b->skel.nchannels,
				       tgt_frame, NULL);
		rec.active = 0;
		if (rc) {
			rc = rt_err_set(err, rc, "%s: frame %d: the retargeter failed (%s)",
					t->path, f, rt_status_name(rc));
			goto out;
		}
		if (keep[f]) {
			if (!rec.taken) {
				rc = rt_err_set(err, RT_ERR_INVALID,
						"%s: frame %d: the retargeter did not call rt_solver_solve "
						"(was the bench linked with --wrap?)",
						t->path, f);
				goto out;
			}
			t->src_frame[slot++] = f;
		}
	}
out:
	rec.t = NULL;
	rec.active = 0;
	free(rec.anchor);
	rec.anchor = NULL;
	rt_retargeter_free(&r);
	if (rig)
		rt_rig_free(rig);
	free(rig);
	free(tgt);
	free(keep);
	free(tgt_frame);
	if (rc)
		bench_take_free(t);
	return rc;
}

static void take_name(bench_take *t, const char *path)
{
	const char *base = strrchr(path, '/');
	base = base ? base + 1 : path;
	snprintf(t->name, sizeof t->name, "%s", base);
	char *dot = strrchr(t->name, '.');
	if (dot && !strcmp(dot, ".bvh"))
		*dot = 0;
	snprintf(t->path, sizeof t->path, "%s", path);
}

int bench_take_record_file(bench_take *t, const char *path, const bench_record_opts *o,
			   rt_err *err)
{
	memset(t, 0, sizeof *t);
	take_name(t, path);
	rt_bvh b;
	int rc = rt_bvh_load(path, &b, err);
	if (rc)
		return rc;
	rc = record_bvh(t, &b, o, err);
	rt_bvh_free(&b);
	return rc;
}

/* ------------------------------------------------------------ synthetic */

/* xorshift64*: the synthetic take is the same on every machine. */
static double rnd(uint64_t *s)
{
	*s ^= *s >> 12;
	*s ^= *s << 25;
	*s ^= *s >> 27;
	return (double)((*s * 2685821657736338717ull) >> 11) / 9007199254740992.0;
}

/* One joint of the synthetic hierarchy: its offset, its rotation
 * amplitude (degrees) and the index of its parent in writing order. */
typedef struct syn_joint {
	char name[32];
	double off[3];
	double amp;
	int parent;
	int has_end;
	double end[3];
} syn_joint;

#define SYN_ARMS 6
#define SYN_FINGERS 5

/* 1 Hips + 5 spine/neck/head + 2 x 4 leg + 6 x (4 arm + 5 x 3 finger) =
 * 128 joints, every bone of non-zero length, 33 End Sites (head, toes,
 * finger tips): 161 EDM points, 12880 pairs. */
static int syn_build(syn_joint *j)
{
	int n = 0;
#define ADD(nm, px, py, pz, a, par)                                                        \
	(snprintf(j[n].name, sizeof j[n].name, "%s", nm), j[n].off[0] = (px),                \
	 j[n].off[1] = (py), j[n].off[2] = (pz), j[n].amp = (a), j[n].parent = (par),         \
	 j[n].has_end = 0, n++)
	ADD("Hips", 0, 95, 0, 0, -1);
	int sp[4];
	sp[0] = ADD("Spine", 0, 10, 0, 8, 0);
	sp[1] = ADD("Spine1", 0, 11, 0, 8, sp[0]);
	sp[2] = ADD("Spine2", 0, 12, 0, 8, sp[1]);
	sp[3] = ADD("Neck", 0, 14, 0, 10, sp[2]);
	int head = ADD("Head", 0, 9, 1, 15, sp[3]);
	j[head].has_end = 1;
	rt_v3set(j[head].end, 0, 14, 0);
	for (int s = 0; s < 2; s++) {
		const double x = s ? -1 : 1;
		const char *side = s ? "Right" : "Left";
		char nm[32];
		snprintf(nm, sizeof nm, "%sUpLeg", side);
		int a = ADD(nm, 9 * x, -4, 0, 25, 0);
		snprintf(nm, sizeof nm, "%sLeg", side);
		int b = ADD(nm, 0, -42, 1, 30, a);
		snprintf(nm, sizeof nm, "%sFoot", side);
		int c = ADD(nm, 0, -41, -2, 15, b);
		snprintf(nm, sizeof nm, "%sToe", side);
		int d = ADD(nm, 0, -5, 12, 10, c);
		j[d].has_end = 1;
		rt_v3set(j[d].end, 0, 0, 5);
	}
	for (int arm = 0; arm < SYN_ARMS; arm++) {
		const double x = arm % 2 ? -1 : 1;
		const int level = 2 - arm / 2; /* arms 0, 1 on Spine2, ... 4, 5 on Spine */
		char nm[32];
		snprintf(nm, sizeof nm, "Arm%d_Shoulder", arm);
		int a = ADD(nm, 4 * x, 8, 2 - arm / 2, 10, sp[level]);
		snprintf(nm, sizeof nm, "Arm%d_Arm", arm);
		int b = ADD(nm, 14 * x, -1, 0, 35, a);
		snprintf(nm, sizeof nm, "Arm%d_ForeArm", arm);
		int c = ADD(nm, 27 * x, 0, 0, 35, b);
		snprintf(nm, sizeof nm, "Arm%d_Hand", arm);
		int h = ADD(nm, 25 * x, 0, 0, 20, c);
		for (int fi = 0; fi < SYN_FINGERS; fi++) {
			int p = h;
			const double len[3] = {4.5, 3, 2};
			for (int k = 0; k < 3; k++) {
				snprintf(nm, sizeof nm, "Arm%d_Finger%d_%d", arm, fi, k + 1);
				p = ADD(nm, len[k] * x, 0, k == 0 ? (fi - 2) * 1.8 : 0, 20, p);
			}
			j[p].has_end = 1;
			rt_v3set(j[p].end, 1.5 * x, 0, 0);
		}
	}
#undef ADD
	return n;
}

static void syn_write_joint(FILE *f, const syn_joint *j, int n, int i, int depth)
{
	for (int k = 0; k < depth; k++)
		fputc('\t', f);
	fprintf(f, "%s %s\n", i == 0 ? "ROOT" : "JOINT", j[i].name);
	for (int k = 0; k < depth; k++)
		fputc('\t', f);
	fprintf(f, "{\n");
	for (int k = 0; k <= depth; k++)
		fputc('\t', f);
	fprintf(f, "OFFSET %.4f %.4f %.4f\n", j[i].off[0], j[i].off[1], j[i].off[2]);
	for (int k = 0; k <= depth; k++)
		fputc('\t', f);
	fprintf(f, i == 0 ? "CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"
			  : "CHANNELS 3 Zrotation Xrotation Yrotation\n");
	for (int c = i + 1; c < n; c++)
		if (j[c].parent == i)
			syn_write_joint(f, j, n, c, depth + 1);
	if (j[i].has_end) {
		for (int k = 0; k <= depth; k++)
			fputc('\t', f);
		fprintf(f, "End Site\n");
		for (int k = 0; k <= depth; k++)
			fputc('\t', f);
		fprintf(f, "{\n");
		for (int k = 0; k <= depth + 1; k++)
			fputc('\t', f);
		fprintf(f, "OFFSET %.4f %.4f %.4f\n", j[i].end[0], j[i].end[1], j[i].end[2]);
		for (int k = 0; k <= depth; k++)
			fputc('\t', f);
		fprintf(f, "}\n");
	}
	for (int k = 0; k < depth; k++)
		fputc('\t', f);
	fprintf(f, "}\n");
}

/* Joints are generated parents-first but not in depth-first order, so the
 * BVH text is written depth-first and parsed back by the library's own
 * reader: the synthetic take goes through exactly the path a file does.
 * Motion: every rotation channel a sum of two sinusoids (0.2 - 1.2 Hz) at
 * 120 frames per second, the root walking a slow circle. */
static char *syn_bvh_text(int frames, size_t *len)
{
	static syn_joint j[RT_MAX_JOINTS];
	const int n = syn_build(j);
	char *buf = NULL;
	FILE *f = open_memstream(&buf, len);
	if (!f)
		return NULL;
	fprintf(f, "HIERARCHY\n");
	syn_write_joint(f, j, n, 0, 0);
	fprintf(f, "MOTION\nFrames: %d\nFrame Time: 0.0083333\n", frames);

	/* per channel: amplitude split, frequencies, phases (3 per joint) */
	static double fr[RT_MAX_JOINTS][3][2], ph[RT_MAX_JOINTS][3][2], sh[RT_MAX_JOINTS][3];
	uint64_t seed = 0x9e3779b97f4a7c15ull;
	for (int i = 0; i < n; i++)
		for (int c = 0; c < 3; c++) {
			for (int h = 0; h < 2; h++) {
				fr[i][c][h] = 0.2 + rnd(&seed);
				ph[i][c][h] = 2 * M_PI * rnd(&seed);
			}
			sh[i][c] = rnd(&seed);
		}
	/* writing order is depth-first: emit channels in that order */
	int order[RT_MAX_JOINTS], no = 0, stack[RT_MAX_JOINTS], top = 0;
	stack[top++] = 0;
	while (top) {
		int i = stack[--top];
		order[no++] = i;
		for (int c = n - 1; c > i; c--) /* reversed: children pop in order */
			if (j[c].parent == i)
				stack[top++] = c;
	}
	for (int k = 0; k < frames; k++) {
		const double t = k / 120.0;
		for (int q = 0; q < no; q++) {
			const int i = order[q];
			if (i == 0) {
				const double a = 0.15 * 2 * M_PI * t;
				fprintf(f, "%.4f %.4f %.4f %.4f %.4f %.4f", 150 * sin(a),
					95 + 3 * sin(4 * a), 150 * cos(a), 5 * sin(3 * a),
					4 * sin(2 * a + 1), fmod(a * 180 / M_PI + 90, 360) - 180);
				continue;
			}
			for (int c = 0; c < 3; c++) {
				double v = 0;
				for (int h = 0; h < 2; h++)
					v += sin(2 * M_PI * fr[i][c][h] * t + ph[i][c][h]);
				v *= 0.5 * j[i].amp * (0.5 + sh[i][c]);
				fprintf(f, " %.4f", v);
			}
		}
		fputc('\n', f);
	}
	if (fclose(f)) {
		free(buf);
		return NULL;
	}
	return buf;
}

int bench_take_record_synthetic(bench_take *t, int frames, const bench_record_opts *o,
				rt_err *err)
{
	memset(t, 0, sizeof *t);
	snprintf(t->name, sizeof t->name, "synthetic-128");
	snprintf(t->path, sizeof t->path, "synthetic");
	size_t len = 0;
	char *text = syn_bvh_text(frames, &len);
	if (!text)
		return rt_err_set(err, RT_ERR_NOMEM, "out of memory for the synthetic take");
	rt_bvh b;
	int rc = rt_bvh_parse("synthetic", text, len, 1, &b, err);
	free(text);
	if (rc)
		return rc;
	bench_record_opts so = *o;
	if (!so.scale)
		so.scale = "*ForeArm=1.35";
	rc = record_bvh(t, &b, &so, err);
	rt_bvh_free(&b);
	return rc;
}

/* ------------------------------------------------------------ references */

#define REF_CHUNK 250

int bench_take_references(bench_take *t, int iters, rt_err *err)
{
	int64_t t0 = rt_now_ns();
	double (*x)[3] = malloc(sizeof(double[3]) * (size_t)t->np);
	rt_solver s[OBJ_COUNT];
	memset(s, 0, sizeof s);
	int rc = x ? 0 : rt_err_set(err, RT_ERR_NOMEM, "out of memory");
	for (int o = 0; o < OBJ_COUNT && !rc; o++) {
		rc = rt_solver_init(&s[o], t->np, take_w(t, 0), err);
		if (!rc)
			rc = rt_solver_precondition(&s[o], 1, o == OBJ_ANCHORED ? t->mu_pre : 0, err);
	}
	for (int f = 0; f < t->nframes && !rc; f++) {
		for (int o = 0; o < OBJ_COUNT && !rc; o++) {
			rc = rt_solver_set_weights(&s[o], take_w(t, f));
			if (rc) {
				rc = rt_err_set(err, rc, "%s: problem %d: weights rejected", t->name, f);
				break;
			}
			if (o == OBJ_ANCHORED && t->mu[f] > 0)
				rt_solver_set_anchor(&s[o], take_anchor(t, f), t->mu[f]);
			else
				rt_solver_set_anchor(&s[o], NULL, 0);
			memcpy(x, take_start(t, f), sizeof(double[3]) * (size_t)t->np);
			/* gtol 0: only the iteration cap or a stall stops it. In
			 * chunks, so that a problem converged to working
			 * precision stops early instead of running its 5000
			 * iterations; a chunk gaining less than 1e-13 relative
			 * is a stall (ten orders below the accuracy target). */
			double fv = INFINITY;
			for (int done = 0; done < iters && !rc;) {
				const int chunk = iters - done < REF_CHUNK ? iters - done : REF_CHUNK;
				rt_solve_info info;
				rc = rt_solver_solve(&s[o], take_d(t, f), x, chunk, 0.0, 0, &info);
				done += chunk;
				const double fn = bench_objective_value(t, f, (bench_objective)o,
									(const double(*)[3])x);
				const int stall = !(fv - fn > 1e-13 * fn) || info.iterations < chunk;
				fv = fmin(fv, fn);
				if (stall)
					break;
			}
			t->ref[o][f] = fv;
		}
		/* Without an anchor the two objectives are the same function:
		 * keep the better of the two runs for both. */
		if (!rc && !(t->mu[f] > 0)) {
			double m = fmin(t->ref[0][f], t->ref[1][f]);
			t->ref[0][f] = t->ref[1][f] = m;
		}
	}
	for (int o = 0; o < OBJ_COUNT; o++)
		rt_solver_free(&s[o]);
	free(x);
	t->ref_seconds = (double)(rt_now_ns() - t0) / 1e9;
	return rc;
}

/* ------------------------------------------------------------ replay */

int bench_take_replay(bench_take *t)
{
	rt_retarget_opts ro;
	rt_retarget_opts_default(&ro);
	rt_solver s;
	double (*x)[3] = malloc(sizeof(double[3]) * (size_t)t->np);
	int same = 0;
	if (x && !rt_solver_init(&s, t->np, take_w(t, 0), NULL)) {
		s.pre_tol = t->pre_tol;
		s.pre_turn = t->pre_turn;
		if (!ro.precondition || !rt_solver_precondition(&s, 1, ro.temporal, NULL))
			for (int f = 0; f < t->nframes; f++) {
				if (rt_solver_set_weights(&s, take_w(t, f)))
					continue;
				rt_solver_set_anchor(&s, t->mu[f] > 0 ? take_anchor(t, f) : NULL,
						     t->mu[f]);
				s.lambda = t->prod_lambda[f];
				memcpy(x, take_start(t, f), sizeof(double[3]) * (size_t)t->np);
				if (rt_solver_solve(&s, take_d(t, f), x, t->prod_cap[f],
						    t->prod_gtol[f], 0, NULL))
					continue;
				/* the preconditioner's build pose depends on the
				 * retargeter's other solves (cuts, limb repairs),
				 * which are not replayed: close, not bit for bit */
				const double v = bench_objective_value(t, f, OBJ_ANCHORED,
								       (const double(*)[3])x);
				same += fabs(v - t->prod_obj[f]) <= 1e-6 * fabs(t->prod_obj[f]);
			}
		rt_solver_free(&s);
	}
	free(x);
	t->replay_identical = same;
	return same;
}
