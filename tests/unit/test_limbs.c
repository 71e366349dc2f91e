/* Elbows and knees: which hinges they are (rig->limb), the wrong-way and
 * pop counts of --report (rt_metrics) on constructed poses, the solver's
 * bend-side term, and the retargeter keeping knees on the source's side
 * where it used to fold them (CMU 13_29, legs 30% longer; from the shared
 * folder, skipped when it is absent). */
#include <math.h>
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include <cmocka.h>

#include "rt_bvh.h"
#include "rt_math.h"
#include "rt_metrics.h"
#include "rt_retarget.h"

static void load_rig(const char *path, rt_bvh *src, rt_rig *rig, const char **scales, int ns)
{
	rt_err err;
	assert_int_equal(rt_bvh_load(path, src, &err), 0);
	rt_skeleton tgt = src->skel;
	for (int i = 0; i < ns; i++)
		assert_true(rt_skel_scale_arg(&tgt, scales[i], &err) > 0);
	int map[RT_MAX_JOINTS];
	for (int j = 0; j < RT_MAX_JOINTS; j++)
		map[j] = j;
	assert_int_equal(rt_rig_build(rig, &src->skel, &tgt, map, &err), 0);
}

static const char *mid_name(const rt_rig *rig, int i)
{
	return rig->tgt.joints[rig->pt_joint[rig->hinge[rig->limb[i]][1]]].name;
}

/* the limbs of the three bundled skeleton families are exactly their
 * elbows and knees */
static void test_limbs_found(void **state)
{
	(void)state;
	static const struct {
		const char *file;
		const char *mid[4];
	} fam[] = {
		{"cmu-mb_13_29-short.bvh", {"LeftLeg", "RightLeg", "LeftForeArm", "RightForeArm"}},
		{"cmu-3dsmax_131_01-short.bvh", {"LeftKnee", "RightKnee", "LeftElbow", "RightElbow"}},
		{"cmu-daz-scaled_60_01-short.bvh", {"rForeArm", "lForeArm", "rShin", "lShin"}},
	};
	for (size_t f = 0; f < sizeof fam / sizeof *fam; f++) {
		char path[512];
		snprintf(path, sizeof path, "%s/%s", RT_TEST_DATA, fam[f].file);
		static rt_bvh src;
		rt_rig rig;
		load_rig(path, &src, &rig, NULL, 0);
		assert_int_equal(rig.nlimbs, 4);
		for (int k = 0; k < 4; k++) {
			int found = 0;
			for (int i = 0; i < rig.nlimbs; i++)
				found += !strcmp(mid_name(&rig, i), fam[f].mid[k]);
			if (found != 1)
				fail_msg("%s: %s is not one limb", fam[f].file, fam[f].mid[k]);
		}
		rt_rig_free(&rig);
		rt_bvh_free(&src);
	}
}

/* Turn point b of hinge (a, b, c) about the line a-c by angle. */
static void turn_mid(double (*x)[3], const int *k, double angle)
{
	double u[3], v[3], q[4], r[3];
	rt_v3sub(u, x[k[2]], x[k[0]]);
	rt_v3normalize(u);
	rt_qaxis(q, u, angle);
	rt_v3sub(v, x[k[1]], x[k[0]]);
	rt_qrot(r, q, v);
	rt_v3add(x[k[1]], x[k[0]], r);
}

/* Set hinge (a, b, c)'s bend: b moved so that its offset from the line a-c
 * is frac x |ab|, in the plane it bends in now, bones kept. */
static void set_bend(double (*x)[3], const int *k, double frac)
{
	double ac[3], ab[3], e[3];
	rt_v3sub(ac, x[k[2]], x[k[0]]);
	rt_v3sub(ab, x[k[1]], x[k[0]]);
	double l1 = rt_v3norm(ab), l2 = rt_v3dist(x[k[1]], x[k[2]]);
	rt_v3normalize(ac);
	rt_v3axpy(e, ab, -rt_v3dot(ab, ac), ac);
	rt_v3normalize(e);
	/* b = a + s ac + h e with h = frac l1, |b - a| = l1; c on the line
	 * at the distance that keeps the lower bone */
	double h = frac * l1, s = sqrt(l1 * l1 - h * h), t = sqrt(l2 * l2 - h * h);
	double b[3], c[3];
	rt_v3axpy(b, x[k[0]], s, ac);
	rt_v3axpy(b, b, h, e);
	rt_v3axpy(c, x[k[0]], s + t, ac);
	rt_v3copy(x[k[1]], b);
	rt_v3copy(x[k[2]], c);
}

/* A constructed folded knee: the definition's two thresholds (bend > 10% of
 * the upper bone in both, directions more than 120 degrees apart), each
 * side of them, and --report's count through rt_metrics_add. */
static void test_wrong_way_knee(void **state)
{
	(void)state;
	char path[512];
	snprintf(path, sizeof path, "%s/cmu-mb_13_29-short.bvh", RT_TEST_DATA);
	static rt_bvh src;
	rt_rig rig;
	load_rig(path, &src, &rig, NULL, 0);
	int knee = -1;
	for (int i = 0; i < rig.nlimbs; i++)
		if (!strcmp(mid_name(&rig, i), "LeftLeg"))
			knee = rig.limb[i];
	assert_true(knee >= 0);
	const int *k = rig.hinge[knee];
	double pos[RT_MAX_JOINTS][3], end[RT_MAX_JOINTS][3], p[RT_MAX_POINTS][3], x[RT_MAX_POINTS][3];
	rt_skel_fk(&src.skel, src.motion + 120 * (size_t)src.skel.nchannels, pos, NULL, end);
	rt_rig_src_points(&rig, (const double(*)[3])pos, (const double(*)[3])end, p);
	const size_t sz = sizeof(double[3]) * (size_t)rig.np;

	set_bend(p, k, 0.3); /* the source's knee clearly bent */
	memcpy(x, p, sz);
	assert_false(rt_metrics_wrong_way(&rig, knee, (const double(*)[3])p, (const double(*)[3])x));
	turn_mid(x, k, M_PI); /* folded backwards */
	assert_true(rt_metrics_wrong_way(&rig, knee, (const double(*)[3])p, (const double(*)[3])x));
	assert_true(rt_metrics_any_mirrored(&rig, (const double(*)[3])p, (const double(*)[3])x));
	/* 125 degrees away: wrong; 115: not */
	memcpy(x, p, sz);
	turn_mid(x, k, 125 * M_PI / 180);
	assert_true(rt_metrics_wrong_way(&rig, knee, (const double(*)[3])p, (const double(*)[3])x));
	memcpy(x, p, sz);
	turn_mid(x, k, 115 * M_PI / 180);
	assert_false(rt_metrics_wrong_way(&rig, knee, (const double(*)[3])p, (const double(*)[3])x));
	/* the output's bend 12% of the thigh, folded: wrong; 8%: not */
	memcpy(x, p, sz);
	set_bend(x, k, 0.12);
	turn_mid(x, k, M_PI);
	assert_true(rt_metrics_wrong_way(&rig, knee, (const double(*)[3])p, (const double(*)[3])x));
	memcpy(x, p, sz);
	set_bend(x, k, 0.08);
	turn_mid(x, k, M_PI);
	assert_false(rt_metrics_wrong_way(&rig, knee, (const double(*)[3])p, (const double(*)[3])x));
	/* the source's bend 8%: nothing to get wrong */
	double q[RT_MAX_POINTS][3];
	memcpy(q, p, sz);
	set_bend(q, k, 0.08);
	memcpy(x, q, sz);
	turn_mid(x, k, M_PI);
	assert_false(rt_metrics_wrong_way(&rig, knee, (const double(*)[3])q, (const double(*)[3])x));

	/* --report: 3 frames folded out of 10, the others not */
	rt_metrics m;
	rt_err err;
	assert_int_equal(rt_metrics_init(&m, &rig, &err), 0);
	for (int f = 0; f < 10; f++) {
		memcpy(x, p, sz);
		if (f >= 4 && f < 7)
			turn_mid(x, k, M_PI);
		rt_metrics_add(&m, (const double(*)[3])p, (const double(*)[3])x);
	}
	rt_quality qq;
	rt_metrics_result(&m, &qq);
	assert_int_equal(qq.mirrored_frames, 3);
	rt_metrics_free(&m);
	rt_rig_free(&rig);
	rt_bvh_free(&src);
}

/* Pops: a frame whose summed point acceleration is over 20x the source's.
 * The source moves at constant acceleration; an output that follows it
 * with an offset has none, one that steps by 0.5 units at frame 5 has two
 * (frames 5 and 6: second differences +step and -step), a step of 1e-4
 * units none. */
static void test_pops(void **state)
{
	(void)state;
	char path[512];
	snprintf(path, sizeof path, "%s/cmu-mb_13_29-short.bvh", RT_TEST_DATA);
	static rt_bvh src;
	rt_rig rig;
	load_rig(path, &src, &rig, NULL, 0);
	double pos[RT_MAX_JOINTS][3], end[RT_MAX_JOINTS][3], p0[RT_MAX_POINTS][3];
	rt_skel_fk(&src.skel, src.motion, pos, NULL, end);
	rt_rig_src_points(&rig, (const double(*)[3])pos, (const double(*)[3])end, p0);
	static const double steps[] = {0, 0.5, 1e-4};
	static const long want[] = {0, 2, 0};
	for (int c = 0; c < 3; c++) {
		rt_metrics m;
		rt_err err;
		assert_int_equal(rt_metrics_init(&m, &rig, &err), 0);
		for (int f = 0; f < 12; f++) {
			double p[RT_MAX_POINTS][3], x[RT_MAX_POINTS][3];
			for (int q = 0; q < rig.np; q++) {
				rt_v3copy(p[q], p0[q]);
				p[q][0] += 0.01 * f * f; /* acceleration 0.02 a frame */
				rt_v3copy(x[q], p[q]);
				x[q][1] += 3 + (f >= 5 ? steps[c] : 0);
			}
			rt_metrics_add(&m, (const double(*)[3])p, (const double(*)[3])x);
		}
		rt_quality q;
		rt_metrics_result(&m, &q);
		assert_int_equal(q.pop_frames, want[c]);
		rt_metrics_free(&m);
	}
	rt_rig_free(&rig);
	rt_bvh_free(&src);
}

/* The solver's bend-side term: three points whose distances (bones 1, the
 * ends 1.6 apart) fit the middle point at x = +0.6 or -0.6 equally. From a
 * start at -0.6 (an exact solution, zero gradient) the term asking for
 * >= 0.3 along +x brings it to +0.6, stress 0, with and without the
 * preconditioner; without the term it stays. Bad terms are refused. */
static void test_solver_sides(void **state)
{
	(void)state;
	const double w[3] = {100, 1, 100}; /* pairs (0,1), (0,2), (1,2) */
	const double d[3] = {1, 1.6, 1};
	for (int pre = 0; pre < 2; pre++)
		for (int on = 0; on < 2; on++) {
			rt_solver s;
			rt_err err;
			assert_int_equal(rt_solver_init(&s, 3, w, &err), 0);
			if (pre)
				assert_int_equal(rt_solver_precondition(&s, 1, 0, &err), 0);
			rt_side side = {.a = 0, .b = 1, .c = 2, .lam = 0.5, .e = {1, 0, 0},
					.margin = 0.3, .k = 100};
			assert_int_equal(rt_solver_set_sides(&s, &side, on), 0);
			double x[3][3] = {{0, 0, 0}, {-0.6, 0.8, 0}, {0, 1.6, 0}};
			rt_solve_info info;
			assert_int_equal(rt_solver_solve(&s, d, x, 500, 1e-9, 0, &info), 0);
			double bx = x[1][0] - 0.5 * (x[0][0] + x[2][0]);
			if (on) {
				assert_true(bx > 0.59 && bx < 0.61);
				assert_true(info.stress < 1e-8);
			} else {
				assert_float_equal(bx, -0.6, 1e-9);
			}
			rt_side bad = side;
			bad.c = 3;
			assert_int_equal(rt_solver_set_sides(&s, &bad, 1), RT_ERR_INVALID);
			bad = side;
			bad.k = NAN;
			assert_int_equal(rt_solver_set_sides(&s, &bad, 1), RT_ERR_INVALID);
			assert_int_equal(rt_solver_set_sides(&s, &side, RT_SOLVER_MAX_SIDES + 1),
					 RT_ERR_INVALID);
			assert_int_equal(s.nsides, on);
			rt_solver_free(&s);
		}
}

/* The case: CMU 13_29 with legs 30% longer folded a knee for 84
 * frames (runs of 33 and 51). Now none, and no pop. The bend-side term
 * off (bend_side = 0) still folds it: the test can fail. */
static void test_13_29_legs(void **state)
{
	(void)state;
	const char *path = RT_SHARED_MOCAP "/cmu-mb_13_29.bvh";
	if (access(path, R_OK) != 0) {
		print_message("%s not available, skipped\n", path);
		skip();
	}
	static rt_bvh src;
	rt_rig rig;
	const char *sc[] = {"*Leg=1.3"};
	load_rig(path, &src, &rig, sc, 1);
	long wrong[2] = {0, 0}, pops[2] = {0, 0};
	for (int on = 0; on < 2; on++) {
		rt_retarget_opts o;
		rt_retarget_opts_default(&o);
		o.budget_ms = 0;
		if (!on)
			o.bend_side = 0;
		rt_retargeter rt;
		rt_metrics m;
		rt_err err;
		assert_int_equal(rt_retargeter_init(&rt, &rig, &o, &err), 0);
		assert_int_equal(rt_metrics_init(&m, &rig, &err), 0);
		double *out = calloc((size_t)rig.tgt.nchannels, sizeof(double));
		double pos[RT_MAX_JOINTS][3], end[RT_MAX_JOINTS][3], sp[RT_MAX_POINTS][3],
			op[RT_MAX_POINTS][3];
		/* cold from frame 2263, as the issue cut it: the fold held
		 * until frame 2313 */
		for (int f = 2263; f < 2400; f++) {
			const double *sf = src.motion + (size_t)f * src.skel.nchannels;
			assert_int_equal(rt_retarget_frame(&rt, sf, out, NULL), 0);
			rt_skel_fk(&src.skel, sf, pos, NULL, end);
			rt_rig_src_points(&rig, (const double(*)[3])pos, (const double(*)[3])end, sp);
			rt_skel_fk(&rig.tgt, out, pos, NULL, end);
			rt_rig_tgt_points(&rig, (const double(*)[3])pos, (const double(*)[3])end, op);
			rt_metrics_add(&m, (const double(*)[3])sp, (const double(*)[3])op);
		}
		rt_quality q;
		rt_metrics_result(&m, &q);
		wrong[on] = q.mirrored_frames;
		pops[on] = q.pop_frames;
		rt_metrics_free(&m);
		rt_retargeter_free(&rt);
		free(out);
	}
	print_message("13_29 legs x1.3, frames 2263-2399 cold from 2263: wrong-way %ld without the "
		      "bend-side term, %ld with (pops %ld)\n",
		      wrong[0], wrong[1], pops[1]);
	assert_true(wrong[0] > 0);
	assert_int_equal(wrong[1], 0);
	assert_int_equal(pops[1], 0);
	rt_rig_free(&rig);
	rt_bvh_free(&src);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_limbs_found),
		cmocka_unit_test(test_wrong_way_knee),
		cmocka_unit_test(test_pops),
		cmocka_unit_test(test_solver_sides),
		cmocka_unit_test(test_13_29_legs),
	};
	return cmocka_run_group_tests(tests, NULL, NULL);
}
