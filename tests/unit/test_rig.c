/* Rig: points, tau (eq. 2), weights (eq. 6), scale factors, joint maps,
 * and the alignment / flip repair of rt_pose. */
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
#include "rt_pose.h"
#include "rt_rig.h"
#include "rt_solver.h"

static void add_joint(rt_skeleton *s, const char *name, int parent, double x,
		      double y, double z, int nchan)
{
	rt_joint *j = &s->joints[s->njoints];
	memset(j, 0, sizeof *j);
	snprintf(j->name, sizeof j->name, "%s", name);
	j->parent = parent;
	rt_v3set(j->offset, x, y, z);
	j->nchan = nchan;
	static const unsigned char six[6] = {RT_CH_XPOS, RT_CH_YPOS, RT_CH_ZPOS,
					     RT_CH_ZROT, RT_CH_YROT, RT_CH_XROT};
	for (int c = 0; c < nchan; c++)
		j->chan[c] = six[6 - nchan + c];
	j->chan_base = s->nchannels;
	s->nchannels += nchan;
	s->njoints++;
}

/* root -> A (zero length) -> B (0,1,0) -> C (0,1,0) + End Site (0,0.5,0)
 * root -> D (1,0,0) */
static void small_skeleton(rt_skeleton *s)
{
	memset(s, 0, sizeof *s);
	add_joint(s, "root", -1, 0, 0, 0, 6);
	add_joint(s, "A", 0, 0, 0, 0, 3);
	add_joint(s, "B", 1, 0, 1, 0, 3);
	add_joint(s, "C", 2, 0, 1, 0, 3);
	s->joints[3].has_end = 1;
	rt_v3set(s->joints[3].end_offset, 0, 0.5, 0);
	add_joint(s, "D", 0, 1, 0, 0, 3);
}

static void identity_map(int *map)
{
	for (int j = 0; j < RT_MAX_JOINTS; j++)
		map[j] = j;
}

static void test_points_tau_weights(void **state)
{
	(void)state;
	rt_skeleton s;
	small_skeleton(&s);
	int map[RT_MAX_JOINTS];
	identity_map(map);
	rt_rig rig;
	rt_err err;
	assert_int_equal(rt_rig_build(&rig, &s, &s, map, &err), 0);
	/* root, B, C, C's End Site, D: A is merged into root */
	assert_int_equal(rig.np, 5);
	assert_int_equal(rig.joint_pt[1], rig.joint_pt[0]);
	assert_int_equal(rig.pt_joint[1], 2);
	assert_int_equal(rig.pt_end[3], 1);
	assert_int_equal(rig.pt_parent[3], 2);
	/* tau(end, D) = 0.5 + 1 + 1 + 1 */
	int k = rt_pair_index(5, 3, 4);
	assert_float_equal(rig.tau_src[k], 3.5, 1e-6);
	assert_int_equal(rig.path_pts[k], 5);
	assert_int_equal(rig.pmax, 5);
	/* omega = (Pmax - |Puv| + 2) / Pmax */
	assert_float_equal(rig.omega[k], 2.0 / 5.0, 1e-12);
	int kb = rt_pair_index(5, 1, 2); /* B-C: a bone */
	assert_float_equal(rig.omega[kb], 1.0, 1e-12);
	assert_float_equal(rig.w[kb], rig.bone_weight, 1e-12);
	for (int i = 0; i < rig.npairs; i++) {
		assert_true(isfinite(rig.ratio[i]) && isfinite(rig.w[i]));
		assert_float_equal(rig.ratio[i], 1.0, 1e-6);
	}
	/* one hinge: root-B-C (B has one child); C has a single child (its
	 * End Site) too */
	assert_int_equal(rig.nhinges, 2);
	rt_rig_free(&rig);
}

static void test_zero_source_bone(void **state)
{
	(void)state;
	/* the source has a zero-length D, the target does not: no NaN, and
	 * the bone keeps the target length */
	rt_skeleton s, t;
	small_skeleton(&s);
	small_skeleton(&t);
	rt_v3set(s.joints[4].offset, 0, 0, 0);
	int map[RT_MAX_JOINTS];
	identity_map(map);
	rt_rig rig;
	rt_err err;
	assert_int_equal(rt_rig_build(&rig, &s, &t, map, &err), 0);
	assert_int_equal(rig.np, 5);
	double p[5][3] = {{0, 0, 0}, {0, 1, 0}, {0, 2, 0}, {0, 2.5, 0}, {0, 0, 0}};
	double d[10];
	rt_rig_target_distances(&rig, (const double(*)[3])p, d);
	for (int i = 0; i < rig.npairs; i++)
		assert_true(isfinite(d[i]) && isfinite(rig.w[i]));
	assert_float_equal(d[rt_pair_index(5, 0, 4)], 1.0, 1e-9);
	rt_rig_free(&rig);
}

static void test_scale(void **state)
{
	(void)state;
	rt_skeleton s;
	rt_err err;
	small_skeleton(&s);
	assert_int_equal(rt_skel_scale_arg(&s, "B=2", &err), 1);
	assert_float_equal(s.joints[3].offset[1], 2.0, 1e-12); /* bone B->C */
	assert_float_equal(s.joints[2].offset[1], 1.0, 1e-12); /* untouched */
	assert_int_equal(rt_skel_scale_arg(&s, "C=2", &err), 1);
	assert_float_equal(s.joints[3].end_offset[1], 1.0, 1e-12);
	assert_int_equal(rt_skel_scale_arg(&s, "[BC]=1", &err), 2); /* a glob */
	assert_true(rt_skel_scale_arg(&s, "Nope*=1.2", &err) < 0);
	assert_non_null(strstr(err.msg, "no joint matches"));
	assert_true(rt_skel_scale_arg(&s, "B=0", &err) < 0);
	assert_non_null(strstr(err.msg, "positive"));
	assert_true(rt_skel_scale_arg(&s, "B=-1", &err) < 0);
	assert_true(rt_skel_scale_arg(&s, "B=nan", &err) < 0);
	assert_true(rt_skel_scale_arg(&s, "B=1.2x", &err) < 0);
	assert_non_null(strstr(err.msg, "not a number"));
	assert_true(rt_skel_scale_arg(&s, "B", &err) < 0);
	assert_non_null(strstr(err.msg, "NAME=FACTOR"));
}

static void write_file(const char *path, const char *text)
{
	FILE *f = fopen(path, "w");
	assert_non_null(f);
	fputs(text, f);
	fclose(f);
}

static void test_namemap(void **state)
{
	(void)state;
	rt_namemap m;
	rt_err err;
	const char *p = "test_rig.map.tmp";
	write_file(p, "# comment\n\nA B\r\nC = D # trailing\n\tE\tF\n");
	assert_int_equal(rt_namemap_load(p, &m, &err), 0);
	assert_int_equal(m.n, 3);
	assert_string_equal(m.src[1], "C");
	assert_string_equal(m.tgt[1], "D");
	assert_string_equal(m.tgt[2], "F");
	write_file(p, "A B\nlonely\n");
	assert_int_equal(rt_namemap_load(p, &m, &err), RT_ERR_PARSE);
	assert_non_null(strstr(err.msg, ":2:"));
	write_file(p, "A B\nC B\n");
	assert_int_equal(rt_namemap_load(p, &m, &err), RT_ERR_PARSE);
	assert_non_null(strstr(err.msg, "mapped twice"));
	write_file(p, "# nothing\n");
	assert_int_equal(rt_namemap_load(p, &m, &err), RT_ERR_PARSE);
	remove(p);
	assert_int_equal(rt_namemap_load("/nonexistent/x.map", &m, &err), RT_ERR_IO);
}

static void test_match_real_pair(void **state)
{
	(void)state;
	rt_skeleton a, b;
	rt_err err;
	assert_int_equal(rt_bvh_load_skeleton(RT_TEST_DATA "/cmu-mb_13_29-short.bvh", &a, &err), 0);
	assert_int_equal(rt_bvh_load_skeleton(RT_TEST_DATA "/cmu-3dsmax_131_01-short.bvh", &b, &err), 0);
	int map[RT_MAX_JOINTS];
	/* names differ: by name it must fail and say so */
	assert_true(rt_match_joints(&a, &b, NULL, "t.bvh", map, &err) < 0);
	assert_non_null(strstr(err.msg, "--map"));
	rt_namemap m;
	assert_int_equal(rt_namemap_load(RT_TEST_DATA "/cmu-mb-to-3dsmax.map", &m, &err), 0);
	assert_int_equal(rt_match_joints(&a, &b, &m, "t.bvh", map, &err), 0);
	for (int j = 0; j < b.njoints; j++)
		assert_int_equal(map[j], j); /* same tree, same order */
	/* a wrong map (two joints swapped across branches) is caught */
	char tmp[RT_NAME_LEN];
	strcpy(tmp, m.src[4]);
	strcpy(m.src[4], m.src[9]);
	strcpy(m.src[9], tmp);
	assert_true(rt_match_joints(&a, &b, &m, "t.bvh", map, &err) < 0);
	assert_non_null(strstr(err.msg, "hangs from"));
	rt_rig rig;
	assert_int_equal(rt_namemap_load(RT_TEST_DATA "/cmu-mb-to-3dsmax.map", &m, &err), 0);
	assert_int_equal(rt_match_joints(&a, &b, &m, "t.bvh", map, &err), 0);
	assert_int_equal(rt_rig_build(&rig, &a, &b, map, &err), 0);
	/* subject 131 is smaller: shorter forearms (LeftElbow -> LeftWrist) */
	int pw = rig.joint_pt[20], pe = rig.joint_pt[19];
	int k = rt_pair_index(rig.np, pe, pw);
	assert_true(rig.ratio[k] < 1.0 && rig.ratio[k] > 0.8);
	rt_rig_free(&rig);
}

/* --------------------------------------------------------- rt_pose */

static void test_align_no_reflection(void **state)
{
	(void)state;
	rt_skeleton s;
	small_skeleton(&s);
	int map[RT_MAX_JOINTS];
	identity_map(map);
	rt_rig rig;
	rt_err err;
	assert_int_equal(rt_rig_build(&rig, &s, &s, map, &err), 0);
	rig.leg_ratio = 1.0;
	double p[5][3] = {{0.1, 1, 0}, {0.2, 2, 0.1}, {0.5, 2.8, 0.3}, {0.6, 3.2, 0.2}, {1.1, 1, -0.2}};
	/* a rotated and shifted copy comes back onto p */
	double x[5][3], q[4], ax[3] = {0.3, 0.8, -0.5};
	rt_v3normalize(ax);
	rt_qaxis(q, ax, 2.0);
	for (int i = 0; i < 5; i++) {
		rt_qrot(x[i], q, p[i]);
		x[i][0] += 5;
	}
	assert_int_equal(rt_pose_align(&rig, (const double(*)[3])p, NULL, x), 0);
	for (int i = 0; i < 5; i++)
		for (int c = 0; c < 3; c++)
			assert_float_equal(x[i][c], p[i][c], 1e-9);
	/* a mirror image is detected and repaired (same distances) */
	for (int i = 0; i < 5; i++) {
		rt_qrot(x[i], q, p[i]);
		x[i][2] = -x[i][2];
	}
	double xm[5][3];
	memcpy(xm, x, sizeof xm);
	assert_int_equal(rt_pose_align(&rig, (const double(*)[3])p, NULL, x), 1);
	for (int i = 0; i < 5; i++)
		for (int c = 0; c < 3; c++)
			assert_float_equal(x[i][c], p[i][c], 1e-9);
	/* with the solve's start as the reference: repaired when the start is
	 * the source-like pose (the solve went through a reflection) ... */
	memcpy(x, xm, sizeof x);
	assert_int_equal(rt_pose_align(&rig, (const double(*)[3])p, (const double(*)[3])p, x), 1);
	for (int i = 0; i < 5; i++)
		for (int c = 0; c < 3; c++)
			assert_float_equal(x[i][c], p[i][c], 1e-9);
	/* ... and kept when the start is the mirror image itself, placed by
	 * a proper rotation (a warm solve that did not move: no reflection) */
	double a[5][3], b[5][3], cx[3] = {0, 0, 0}, cp[3] = {0, 0, 0}, ya[5][3], qa[4], r0[3];
	for (int i = 0; i < 5; i++)
		for (int c = 0; c < 3; c++) {
			cx[c] += xm[i][c] / 5;
			cp[c] += p[i][c] / 5;
		}
	for (int i = 0; i < 5; i++) {
		rt_v3sub(a[i], xm[i], cx);
		rt_v3sub(b[i], p[i], cp);
	}
	rt_best_rotation(5, (const double(*)[3])a, (const double(*)[3])b, NULL, qa);
	rt_qrot(r0, qa, a[0]);
	for (int i = 0; i < 5; i++) {
		rt_qrot(ya[i], qa, a[i]);
		for (int c = 0; c < 3; c++)
			ya[i][c] += p[0][c] - r0[c];
	}
	memcpy(x, xm, sizeof x);
	assert_int_equal(rt_pose_align(&rig, (const double(*)[3])p, (const double(*)[3])ya, x), 0);
	for (int i = 0; i < 5; i++)
		for (int c = 0; c < 3; c++)
			assert_float_equal(x[i][c], ya[i][c], 1e-9);
	rt_rig_free(&rig);
}

static void test_limb_repair(void **state)
{
	(void)state;
	rt_skeleton s;
	small_skeleton(&s);
	int map[RT_MAX_JOINTS];
	identity_map(map);
	rt_rig rig;
	rt_err err;
	assert_int_equal(rt_rig_build(&rig, &s, &s, map, &err), 0);
	/* hinge root-B-C bent towards +x in the source */
	double p[5][3] = {{0, 0, 0}, {0.6, 0.8, 0}, {0, 1.6, 0}, {0, 2.1, 0}, {1, 0, 0}};
	double x[5][3];
	memcpy(x, p, sizeof x);
	x[1][0] = -0.6; /* the same distances along the chain, bent the other way */
	int h = 0;
	while (rig.hinge[h][1] != 1)
		h++;
	assert_true(rt_hinge_mirrored(&rig, h, (const double(*)[3])p, (const double(*)[3])x));
	assert_int_equal(rt_pose_repair_limbs(&rig, (const double(*)[3])p, x), 1);
	for (int c = 0; c < 3; c++)
		assert_float_equal(x[1][c], p[1][c], 1e-12);
	assert_false(rt_hinge_mirrored(&rig, h, (const double(*)[3])p, (const double(*)[3])x));
	/* a straight limb is never called mirrored */
	p[1][0] = 0.0;
	p[1][1] = 1.0;
	p[2][1] = 2.0;
	memcpy(x, p, sizeof x);
	x[1][0] = 0.05;
	assert_int_equal(rt_pose_repair_limbs(&rig, (const double(*)[3])p, x), 0);
	rt_rig_free(&rig);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_points_tau_weights),
		cmocka_unit_test(test_zero_source_bone),
		cmocka_unit_test(test_scale),
		cmocka_unit_test(test_namemap),
		cmocka_unit_test(test_match_real_pair),
		cmocka_unit_test(test_align_no_reflection),
		cmocka_unit_test(test_limb_repair),
	};
	return cmocka_run_group_tests(tests, NULL, NULL);
}
