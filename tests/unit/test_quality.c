/* Quality, the reason the method exists: on takes where hands meet or pass
 * close to the body, retargeted onto forearms 35% longer, the EDM output
 * keeps the contacts far better than rotation transfer, with no mirrored
 * limbs, exact bone lengths and no more jitter.
 *
 * The salsa fixture is bundled (CMU); the Bandai takes are CC BY-NC and
 * read from the shared folder only: those cases skip when it is absent. */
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
#include "rt_metrics.h"
#include "rt_retarget.h"

static void measure(const rt_rig *rig, const rt_bvh *src, rt_method method,
		    rt_quality *q)
{
	rt_err err;
	rt_retarget_opts o;
	rt_retarget_opts_default(&o);
	o.method = method;
	o.budget_ms = 0; /* no wall clock in tests */
	rt_retargeter rt;
	assert_int_equal(rt_retargeter_init(&rt, rig, &o, &err), 0);
	rt_metrics m;
	assert_int_equal(rt_metrics_init(&m, rig, &err), 0);
	double *out = calloc((size_t)rig->tgt.nchannels, sizeof(double));
	double(*pos)[3] = calloc(RT_MAX_JOINTS, sizeof *pos);
	double(*end)[3] = calloc(RT_MAX_JOINTS, sizeof *end);
	double(*sp)[3] = calloc((size_t)rig->np, sizeof *sp);
	double(*op)[3] = calloc((size_t)rig->np, sizeof *op);
	for (int f = 0; f < src->nframes; f++) {
		const double *sf = src->motion + (size_t)f * src->skel.nchannels;
		assert_int_equal(rt_retarget_frame(&rt, sf, out, NULL), 0);
		rt_skel_fk(&src->skel, sf, pos, NULL, end);
		rt_rig_src_points(rig, (const double(*)[3])pos, (const double(*)[3])end, sp);
		rt_skel_fk(&rig->tgt, out, pos, NULL, end);
		rt_rig_tgt_points(rig, (const double(*)[3])pos, (const double(*)[3])end, op);
		rt_metrics_add(&m, (const double(*)[3])sp, (const double(*)[3])op);
	}
	rt_metrics_result(&m, q);
	rt_metrics_free(&m);
	rt_retargeter_free(&rt);
	free(out);
	free(pos);
	free(end);
	free(sp);
	free(op);
}

static void check_take(const char *path, const char *scale)
{
	if (access(path, R_OK) != 0) {
		print_message("%s not available, skipped\n", path);
		skip();
	}
	rt_bvh src;
	rt_err err;
	assert_int_equal(rt_bvh_load(path, &src, &err), 0);
	rt_skeleton tgt = src.skel;
	assert_true(rt_skel_scale_arg(&tgt, scale, &err) > 0);
	int map[RT_MAX_JOINTS];
	for (int j = 0; j < RT_MAX_JOINTS; j++)
		map[j] = j;
	rt_rig rig;
	assert_int_equal(rt_rig_build(&rig, &src.skel, &tgt, map, &err), 0);
	rt_quality e, b;
	measure(&rig, &src, RT_METHOD_EDM, &e);
	measure(&rig, &src, RT_METHOD_ROTATIONS, &b);
	print_message("%s: close-pair error %.5f vs rotations %.5f (ratio %.2f); jitter %.4f vs "
		      "%.4f; mirrored %ld; bone error %.1e\n",
		      path, e.close_mean, b.close_mean, e.close_mean / b.close_mean,
		      e.jitter_ratio, b.jitter_ratio, e.mirrored_frames, e.bone_err_max);
	assert_true(e.close_samples > 0);
	assert_true(e.close_mean <= b.close_mean / 3);
	assert_int_equal(e.mirrored_frames, 0);
	assert_true(e.bone_err_max < 1e-9);
	assert_true(e.jitter_ratio <= b.jitter_ratio);
	rt_rig_free(&rig);
	rt_bvh_free(&src);
}

static void test_salsa(void **state)
{
	(void)state;
	check_take(RT_TEST_DATA "/cmu-daz-scaled_60_01-short.bvh", "*ForeArm=1.35");
}

static void test_slash(void **state)
{
	(void)state;
	check_take(RT_SHARED_MOCAP "/dataset-1_slash_normal_001.bvh", "LowerArm_*=1.35");
}

static void test_punch(void **state)
{
	(void)state;
	check_take(RT_SHARED_MOCAP "/dataset-1_punch_normal_001.bvh", "LowerArm_*=1.35");
}

static void test_bow(void **state)
{
	(void)state;
	check_take(RT_SHARED_MOCAP "/dataset-1_bow_normal_001.bvh", "LowerArm_*=1.35");
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_salsa),
		cmocka_unit_test(test_slash),
		cmocka_unit_test(test_punch),
		cmocka_unit_test(test_bow),
	};
	return cmocka_run_group_tests(tests, NULL, NULL);
}
