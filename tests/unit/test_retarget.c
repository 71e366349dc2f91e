/* The whole pipeline on real captured motion (bundled CMU fixtures). */
#include <math.h>
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <cmocka.h>

#include "rt_bvh.h"
#include "rt_math.h"
#include "rt_metrics.h"
#include "rt_retarget.h"

static const char *fixtures[] = {
	RT_TEST_DATA "/cmu-mb_13_29-short.bvh",
	RT_TEST_DATA "/cmu-3dsmax_131_01-short.bvh",
	RT_TEST_DATA "/cmu-daz-scaled_60_01-short.bvh",
};

static int cmpd(const void *a, const void *b)
{
	double x = *(const double *)a, y = *(const double *)b;
	return (x > y) - (x < y);
}

/* H: 90th percentile of the per-frame vertical extent of all joints (the
 * mocap README's definition). */
static double height_of(const rt_bvh *b)
{
	double(*pos)[3] = malloc(sizeof(double[3]) * RT_MAX_JOINTS);
	double *ext = malloc(sizeof(double) * (size_t)b->nframes);
	for (int f = 0; f < b->nframes; f++) {
		rt_skel_fk(&b->skel, b->motion + (size_t)f * b->skel.nchannels, pos, NULL, NULL);
		double lo = 1e300, hi = -1e300;
		for (int j = 0; j < b->skel.njoints; j++) {
			lo = fmin(lo, pos[j][1]);
			hi = fmax(hi, pos[j][1]);
		}
		ext[f] = hi - lo;
	}
	qsort(ext, (size_t)b->nframes, sizeof(double), cmpd);
	double h = ext[(int)(0.9 * (b->nframes - 1))];
	free(pos);
	free(ext);
	return h;
}

typedef struct run {
	rt_bvh src;
	rt_skeleton tgt;
	rt_rig rig;
	double *out;
	double max_err; /* max joint error vs factor * source, / H */
	double bone_err;
	int deadline_hits;
} run;

/* Retarget a fixture onto itself with every bone scaled by factor and
 * compare each output joint with factor * the source joint. */
static void run_scaled_opts(const char *path, const char *scale, double factor, int paper, run *r)
{
	rt_err err;
	assert_int_equal(rt_bvh_load(path, &r->src, &err), 0);
	r->tgt = r->src.skel;
	if (scale)
		assert_true(rt_skel_scale_arg(&r->tgt, scale, &err) > 0);
	int map[RT_MAX_JOINTS];
	for (int j = 0; j < RT_MAX_JOINTS; j++)
		map[j] = j;
	assert_int_equal(rt_rig_build(&r->rig, &r->src.skel, &r->tgt, map, &err), 0);
	double H = height_of(&r->src);
	rt_retarget_opts o;
	rt_retarget_opts_default(&o);
	if (paper) {
		o.predict = 0;
		o.temporal = 0;
		o.gtol = 1e-8;
		o.iters = 200;
	}
	o.budget_ms = 0; /* no wall clock in tests: the machine is shared */
	rt_retargeter rt;
	assert_int_equal(rt_retargeter_init(&rt, &r->rig, &o, &err), 0);
	const int nc = r->tgt.nchannels;
	r->out = calloc((size_t)r->src.nframes * (size_t)nc, sizeof(double));
	double(*ps)[3] = calloc(RT_MAX_JOINTS, sizeof *ps);
	double(*po)[3] = calloc(RT_MAX_JOINTS, sizeof *po);
	double(*eo)[3] = calloc(RT_MAX_JOINTS, sizeof *eo);
	r->max_err = r->bone_err = 0;
	r->deadline_hits = 0;
	for (int f = 0; f < r->src.nframes; f++) {
		const double *sf = r->src.motion + (size_t)f * r->src.skel.nchannels;
		double *tf = r->out + (size_t)f * nc;
		rt_frame_stats st;
		assert_int_equal(rt_retarget_frame(&rt, sf, tf, &st), 0);
		r->deadline_hits += st.deadline_hit;
		rt_skel_fk(&r->src.skel, sf, ps, NULL, NULL);
		rt_skel_fk(&r->tgt, tf, po, NULL, eo);
		for (int j = 0; j < r->tgt.njoints; j++) {
			double e[3];
			rt_v3scale(e, ps[j], factor);
			r->max_err = fmax(r->max_err, rt_v3dist(e, po[j]) / H);
			int p = r->tgt.joints[j].parent;
			if (p >= 0 && j != r->rig.root) {
				double l = rt_v3dist(po[j], po[p]);
				double l0 = rt_v3norm(r->tgt.joints[j].offset);
				r->bone_err = fmax(r->bone_err, l0 > 0 ? fabs(l - l0) / l0 : l);
			}
		}
	}
	rt_retargeter_free(&rt);
	free(ps);
	free(po);
	free(eo);
}

static void run_scaled(const char *path, const char *scale, double factor, run *r)
{
	run_scaled_opts(path, scale, factor, 0, r);
}

static void run_free(run *r)
{
	rt_rig_free(&r->rig);
	rt_bvh_free(&r->src);
	free(r->out);
}

static void test_identity(void **state)
{
	(void)state;
	for (size_t i = 0; i < sizeof fixtures / sizeof *fixtures; i++) {
		run r;
		run_scaled(fixtures[i], NULL, 1.0, &r);
		print_message("%s: max joint error %.3g H, bone error %.2g\n", fixtures[i],
			      r.max_err, r.bone_err);
		assert_true(r.max_err < 1e-3);
		assert_true(r.bone_err < 1e-9);
		run_free(&r);
	}
}

/* Without the predicted warm start (and its anchor) the solver has the
 * whole inter-frame motion to recover from the previous solution: this
 * exercises the solve itself, to a tight tolerance. */
static void test_identity_unpredicted(void **state)
{
	(void)state;
	for (size_t i = 0; i < sizeof fixtures / sizeof *fixtures; i++) {
		run r;
		run_scaled_opts(fixtures[i], NULL, 1.0, 1, &r);
		print_message("%s (no prediction): max joint error %.3g H\n", fixtures[i], r.max_err);
		assert_true(r.max_err < 1e-3);
		assert_true(r.bone_err < 1e-9);
		run_free(&r);
	}
}

static void test_uniform_scale(void **state)
{
	(void)state;
	for (size_t i = 0; i < sizeof fixtures / sizeof *fixtures; i++) {
		run r;
		run_scaled(fixtures[i], "*=1.2", 1.2, &r);
		print_message("%s x1.2: max joint error %.3g H\n", fixtures[i], r.max_err);
		assert_true(r.max_err < 1e-3);
		assert_true(r.bone_err < 1e-9);
		run_free(&r);
	}
}

static void test_bvh_output_roundtrip(void **state)
{
	(void)state;
	/* what retarget writes reads back as the same skeleton and motion */
	run r;
	run_scaled(fixtures[0], "*ForeArm=1.35", 1.0, &r);
	const char *p = "test_retarget.out.tmp.bvh";
	FILE *f = fopen(p, "w");
	assert_non_null(f);
	assert_int_equal(rt_bvh_write(f, &r.tgt, r.out, r.src.nframes, r.src.frame_time), 0);
	fclose(f);
	rt_bvh back;
	rt_err err;
	assert_int_equal(rt_bvh_load(p, &back, &err), 0);
	assert_int_equal(back.nframes, r.src.nframes);
	assert_int_equal(back.skel.njoints, r.tgt.njoints);
	for (int j = 0; j < r.tgt.njoints; j++) {
		assert_string_equal(back.skel.joints[j].name, r.tgt.joints[j].name);
		for (int c = 0; c < 3; c++)
			assert_float_equal(back.skel.joints[j].offset[c], r.tgt.joints[j].offset[c], 1e-6);
	}
	/* compare poses, not angles (Euler angles wrap) */
	double(*a)[3] = calloc(RT_MAX_JOINTS, sizeof *a);
	double(*b)[3] = calloc(RT_MAX_JOINTS, sizeof *b);
	double worst = 0;
	for (int fr = 0; fr < back.nframes; fr++) {
		rt_skel_fk(&r.tgt, r.out + (size_t)fr * r.tgt.nchannels, a, NULL, NULL);
		rt_skel_fk(&back.skel, back.motion + (size_t)fr * back.skel.nchannels, b, NULL, NULL);
		for (int j = 0; j < r.tgt.njoints; j++)
			worst = fmax(worst, rt_v3dist(a[j], b[j]));
	}
	assert_true(worst < 1e-3);
	free(a);
	free(b);
	rt_bvh_free(&back);
	remove(p);
	run_free(&r);
}

/* A live stream delivers positions only: retargeting them must give the
 * pose the channels give, from the first frame, up to the twists it cannot
 * know (which do not move joints): on the source's own skeleton with
 * longer forearms, and on another one (CMU's MotionBuilder skeleton onto
 * its 3dsMax one through a map: other rest offsets, where a cold start
 * from the rotation-transfer pose used to end 6.2% of the body height
 * away). Returns the largest joint difference over all frames, in body
 * heights (the target's FK, every joint). */
static double positions_vs_channels(const char *tgt_path, const char *map_path, const char *scale)
{
	rt_bvh src, tb;
	rt_err err;
	assert_int_equal(rt_bvh_load(fixtures[0], &src, &err), 0);
	rt_skeleton tgt = src.skel;
	int map[RT_MAX_JOINTS];
	if (tgt_path) {
		assert_int_equal(rt_bvh_load(tgt_path, &tb, &err), 0);
		tgt = tb.skel;
		rt_bvh_free(&tb);
		static rt_namemap m;
		assert_int_equal(rt_namemap_load(map_path, &m, &err), 0);
		assert_int_equal(rt_match_joints(&src.skel, &tgt, &m, tgt_path, map, &err), 0);
	} else {
		for (int j = 0; j < RT_MAX_JOINTS; j++)
			map[j] = j;
	}
	if (scale)
		assert_true(rt_skel_scale_arg(&tgt, scale, &err) > 0);
	rt_rig rig;
	assert_int_equal(rt_rig_build(&rig, &src.skel, &tgt, map, &err), 0);
	const double H = rig.height_tgt;
	rt_retarget_opts o;
	rt_retarget_opts_default(&o);
	o.budget_ms = 0;
	rt_retargeter a, b;
	assert_int_equal(rt_retargeter_init(&a, &rig, &o, &err), 0);
	assert_int_equal(rt_retargeter_init(&b, &rig, &o, &err), 0);
	const int nc = tgt.nchannels;
	double *fa = calloc((size_t)nc, sizeof(double)), *fb = calloc((size_t)nc, sizeof(double));
	double(*pos)[3] = calloc(RT_MAX_JOINTS, sizeof *pos);
	double(*end)[3] = calloc(RT_MAX_JOINTS, sizeof *end);
	double(*pa)[3] = calloc(RT_MAX_JOINTS, sizeof *pa);
	double(*pb)[3] = calloc(RT_MAX_JOINTS, sizeof *pb);
	double(*ea)[3] = calloc(RT_MAX_JOINTS, sizeof *ea);
	double(*eb)[3] = calloc(RT_MAX_JOINTS, sizeof *eb);
	double worst = 0;
	for (int f = 0; f < src.nframes; f++) {
		const double *sf = src.motion + (size_t)f * src.skel.nchannels;
		assert_int_equal(rt_retarget_frame(&a, sf, fa, NULL), 0);
		rt_skel_fk(&src.skel, sf, pos, NULL, end);
		assert_int_equal(rt_retarget_pose(&b, (const double(*)[3])pos, (const double(*)[3])end,
						  NULL, fb, NULL), 0);
		rt_skel_fk(&tgt, fa, pa, NULL, ea);
		rt_skel_fk(&tgt, fb, pb, NULL, eb);
		for (int j = 0; j < tgt.njoints; j++) {
			worst = fmax(worst, rt_v3dist(pa[j], pb[j]) / H);
			if (tgt.joints[j].has_end)
				worst = fmax(worst, rt_v3dist(ea[j], eb[j]) / H);
		}
	}
	rt_retargeter_free(&a);
	rt_retargeter_free(&b);
	rt_rig_free(&rig);
	rt_bvh_free(&src);
	free(fa);
	free(fb);
	free(pos);
	free(end);
	free(pa);
	free(pb);
	free(ea);
	free(eb);
	return worst;
}

static void test_positions_only(void **state)
{
	(void)state;
	/* measured: 4.1e-16 and 3.6e-16 (the same solves; the twists the positions
	 * do not carry move no joint); allowed 1e-9 */
	double w1 = positions_vs_channels(NULL, NULL, "*ForeArm=1.35");
	print_message("positions-only vs channels, forearms 1.35: max joint difference %.3g H\n", w1);
	assert_true(w1 < 1e-9);
	double w2 = positions_vs_channels(fixtures[1], RT_TEST_DATA "/cmu-mb-to-3dsmax.map", NULL);
	print_message("positions-only vs channels, onto the 3dsMax skeleton: max joint difference "
		      "%.3g H\n", w2);
	assert_true(w2 < 1e-9);

	/* the baseline needs rotations; a NaN is refused */
	rt_bvh src;
	rt_err err;
	assert_int_equal(rt_bvh_load(fixtures[0], &src, &err), 0);
	int map[RT_MAX_JOINTS];
	for (int j = 0; j < RT_MAX_JOINTS; j++)
		map[j] = j;
	rt_rig rig;
	assert_int_equal(rt_rig_build(&rig, &src.skel, &src.skel, map, &err), 0);
	rt_retarget_opts o;
	rt_retarget_opts_default(&o);
	double(*pos)[3] = calloc(RT_MAX_JOINTS, sizeof *pos);
	double *fb = calloc((size_t)src.skel.nchannels, sizeof(double));
	rt_skel_fk(&src.skel, src.motion, pos, NULL, NULL);
	rt_retargeter b, c;
	assert_int_equal(rt_retargeter_init(&b, &rig, &o, &err), 0);
	o.method = RT_METHOD_ROTATIONS;
	assert_int_equal(rt_retargeter_init(&c, &rig, &o, &err), 0);
	assert_int_equal(rt_retarget_pose(&c, (const double(*)[3])pos, NULL, NULL, fb, NULL),
			 RT_ERR_INVALID);
	pos[3][1] = NAN;
	assert_int_equal(rt_retarget_pose(&b, (const double(*)[3])pos, NULL, NULL, fb, NULL),
			 RT_ERR_INVALID);
	rt_retargeter_free(&b);
	rt_retargeter_free(&c);
	rt_rig_free(&rig);
	rt_bvh_free(&src);
	free(pos);
	free(fb);
}

static void test_nan_frame_rejected(void **state)
{
	(void)state;
	rt_bvh src;
	rt_err err;
	assert_int_equal(rt_bvh_load(fixtures[0], &src, &err), 0);
	int map[RT_MAX_JOINTS];
	for (int j = 0; j < RT_MAX_JOINTS; j++)
		map[j] = j;
	rt_rig rig;
	assert_int_equal(rt_rig_build(&rig, &src.skel, &src.skel, map, &err), 0);
	rt_retargeter rt;
	assert_int_equal(rt_retargeter_init(&rt, &rig, NULL, &err), 0);
	const int nc = src.skel.nchannels;
	double *out = calloc((size_t)nc, sizeof(double));
	double *bad = malloc(sizeof(double) * (size_t)nc);
	assert_int_equal(rt_retarget_frame(&rt, src.motion, out, NULL), 0);
	double(*x0)[3] = malloc(sizeof(double[3]) * (size_t)rig.np);
	memcpy(x0, rt.x, sizeof(double[3]) * (size_t)rig.np);
	memcpy(bad, src.motion + nc, sizeof(double) * (size_t)nc);
	bad[7] = NAN;
	for (int c = 0; c < nc; c++)
		out[c] = 12345;
	assert_int_equal(rt_retarget_frame(&rt, bad, out, NULL), RT_ERR_INVALID);
	assert_float_equal(out[0], 12345, 0);
	assert_memory_equal(x0, rt.x, sizeof(double[3]) * (size_t)rig.np);
	bad[7] = INFINITY;
	assert_int_equal(rt_retarget_frame(&rt, bad, out, NULL), RT_ERR_INVALID);
	/* the stream goes on */
	rt_frame_stats st;
	assert_int_equal(rt_retarget_frame(&rt, src.motion + nc, out, &st), 0);
	for (int c = 0; c < nc; c++)
		assert_true(isfinite(out[c]));
	free(x0);
	free(out);
	free(bad);
	rt_retargeter_free(&rt);
	rt_rig_free(&rig);
	rt_bvh_free(&src);
}

static void test_deadline(void **state)
{
	(void)state;
	/* A deadline that has always passed by the time the solver looks:
	 * it must say so and still return a finite pose. */
	rt_bvh src;
	rt_err err;
	assert_int_equal(rt_bvh_load(fixtures[0], &src, &err), 0);
	int map[RT_MAX_JOINTS];
	for (int j = 0; j < RT_MAX_JOINTS; j++)
		map[j] = j;
	rt_skeleton tgt = src.skel;
	assert_true(rt_skel_scale_arg(&tgt, "*ForeArm=1.35", &err) > 0);
	rt_rig rig;
	assert_int_equal(rt_rig_build(&rig, &src.skel, &tgt, map, &err), 0);
	rt_retarget_opts o;
	rt_retarget_opts_default(&o);
	o.budget_ms = 1e-6;
	rt_retargeter rt;
	assert_int_equal(rt_retargeter_init(&rt, &rig, &o, &err), 0);
	double *out = calloc((size_t)tgt.nchannels, sizeof(double));
	rt_frame_stats st;
	assert_int_equal(rt_retarget_frame(&rt, src.motion, out, &st), 0);
	assert_int_equal(st.deadline_hit, 1);
	assert_true(st.iterations <= 1);
	for (int c = 0; c < tgt.nchannels; c++)
		assert_true(isfinite(out[c]));
	free(out);
	rt_retargeter_free(&rt);
	rt_rig_free(&rig);
	rt_bvh_free(&src);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_identity),
		cmocka_unit_test(test_identity_unpredicted),
		cmocka_unit_test(test_uniform_scale),
		cmocka_unit_test(test_bvh_output_roundtrip),
		cmocka_unit_test(test_positions_only),
		cmocka_unit_test(test_nan_frame_rejected),
		cmocka_unit_test(test_deadline),
	};
	return cmocka_run_group_tests(tests, NULL, NULL);
}
