/* Unit tests for skeletons, forward kinematics, Euler encoding
 * (daemon/core/rt_skeleton.c) and the rotation helpers (rt_math.c).
 *
 * Rotations are compared as rotations (q and -q are equal), never as
 * Euler angles, which are not unique.
 */
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <setjmp.h>
#include <cmocka.h>

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "rt_bvh.h"
#include "rt_math.h"
#include "rt_skeleton.h"

#define DEG (M_PI / 180.0)

/* ---- helpers --------------------------------------------------------- */

static uint64_t rng = 0x9e3779b97f4a7c15ull;

static double urand(void) /* [0, 1) */
{
	/* splitmix64: deterministic, good enough for test inputs */
	uint64_t z = (rng += 0x9e3779b97f4a7c15ull);
	z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
	z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
	z ^= z >> 31;
	return (double)(z >> 11) * 0x1.0p-53;
}

static double srand1(void) { return 2 * urand() - 1; }

static void random_quat(double q[4])
{
	/* Shoemake: uniform on SO(3) */
	double u1 = urand(), u2 = 2 * M_PI * urand(), u3 = 2 * M_PI * urand();
	double a = sqrt(1 - u1), b = sqrt(u1);

	q[0] = a * sin(u2);
	q[1] = a * cos(u2);
	q[2] = b * sin(u3);
	q[3] = b * cos(u3);
}

/* max_i |a_i - s b_i| for the better sign s */
static double qdist(const double a[4], const double b[4])
{
	double dp = 0, dm = 0;
	int i;

	for (i = 0; i < 4; i++) {
		dp = fmax(dp, fabs(a[i] - b[i]));
		dm = fmax(dm, fabs(a[i] + b[i]));
	}
	return fmin(dp, dm);
}

static void assert_qnear(const double a[4], const double b[4], double tol)
{
	double d = qdist(a, b);

	if (!(d <= tol)) {
		print_error("q (%.17g %.17g %.17g %.17g) vs (%.17g %.17g %.17g %.17g): "
			    "%.3g > %.3g\n",
			    a[0], a[1], a[2], a[3], b[0], b[1], b[2], b[3], d, tol);
		fail();
	}
}

static void assert_vnear(const double a[3], double x, double y, double z, double tol)
{
	if (!(fabs(a[0] - x) <= tol && fabs(a[1] - y) <= tol && fabs(a[2] - z) <= tol)) {
		print_error("(%.17g %.17g %.17g) != (%g %g %g)\n", a[0], a[1], a[2], x, y, z);
		fail();
	}
}

static void axis_q(double q[4], int ax, double deg)
{
	double v[3] = { 0, 0, 0 };

	v[ax] = 1;
	rt_qaxis(q, v, deg * DEG);
}

/* A joint with the given channels starting at channel 0. */
static rt_joint make_joint(int n, const int *chan)
{
	rt_joint j;
	int k;

	memset(&j, 0, sizeof j);
	strcpy(j.name, "j");
	j.parent = -1;
	j.nchan = n;
	for (k = 0; k < n; k++)
		j.chan[k] = (unsigned char)chan[k];
	return j;
}

/* ---- queries and local transforms ------------------------------------ */

static void test_find_and_has_pos(void **state)
{
	static const int rot[3] = { RT_CH_ZROT, RT_CH_XROT, RT_CH_YROT };
	static const int mixed[2] = { RT_CH_YROT, RT_CH_ZPOS };
	rt_skeleton *s = calloc(1, sizeof *s);
	rt_joint j;

	(void)state;
	assert_non_null(s);
	s->njoints = 2;
	strcpy(s->joints[0].name, "Hips");
	strcpy(s->joints[1].name, "Chest");
	assert_int_equal(rt_skel_find(s, "Hips"), 0);
	assert_int_equal(rt_skel_find(s, "Chest"), 1);
	assert_int_equal(rt_skel_find(s, "chest"), -1);
	assert_int_equal(rt_skel_find(s, ""), -1);
	free(s);

	j = make_joint(3, rot);
	assert_int_equal(rt_joint_has_pos(&j), 0);
	j = make_joint(2, mixed);
	assert_int_equal(rt_joint_has_pos(&j), 1);
	j = make_joint(0, NULL);
	assert_int_equal(rt_joint_has_pos(&j), 0);
}

static void test_local_positions(void **state)
{
	static const int chan[3] = { RT_CH_ZPOS, RT_CH_YROT, RT_CH_XPOS };
	rt_joint j = make_joint(3, chan);
	double frame[8] = { 0, 0, 0, 0, 0, 0, 0, 0 }, t[3], q[4];

	(void)state;
	rt_v3set(j.offset, 5, 6, 7);
	j.chan_base = 4;
	frame[4] = -1; /* Z */
	frame[5] = 0;  /* Y rotation */
	frame[6] = 2;  /* X */
	rt_joint_local(&j, frame, t, q);
	/* replaced axis by axis; Y keeps the OFFSET */
	assert_vnear(t, 2, 6, -1, 0);
	assert_qnear(q, (double[4]){ 1, 0, 0, 0 }, 0);

	/* NULL frame: rest pose */
	rt_joint_local(&j, NULL, t, q);
	assert_vnear(t, 5, 6, 7, 0);
}

static void test_local_rotation_order(void **state)
{
	/* "Zrotation Xrotation" with Z = 90, X = 90 is Rz * Rx (intrinsic):
	 * (0,0,1) -> Rx -> (0,-1,0) -> Rz -> (1,0,0). The extrinsic reading
	 * would give (0,-1,0). */
	static const int zx[2] = { RT_CH_ZROT, RT_CH_XROT };
	static const int zyx[3] = { RT_CH_ZROT, RT_CH_YROT, RT_CH_XROT };
	rt_joint j = make_joint(2, zx);
	double frame[3] = { 90, 90, 0 }, t[3], q[4], v[3] = { 0, 0, 1 }, o[3];
	double rz[4], ry[4], rx[4], want[4];

	(void)state;
	rt_joint_local(&j, frame, t, q);
	rt_qrot(o, q, v);
	assert_vnear(o, 1, 0, 0, 1e-15);

	/* ZYX with arbitrary angles equals the explicit product */
	j = make_joint(3, zyx);
	frame[0] = 30;
	frame[1] = -50;
	frame[2] = 170;
	rt_joint_local(&j, frame, t, q);
	axis_q(rz, 2, 30);
	axis_q(ry, 1, -50);
	axis_q(rx, 0, 170);
	rt_qmul(want, rz, ry);
	rt_qmul(want, want, rx);
	assert_qnear(q, want, 1e-15);
}

/* ---- forward kinematics ---------------------------------------------- */

/* root (pos XYZ + Zrot) -> a (Zrot) -> b (Xrot, End Site) */
static void chain(rt_skeleton *s)
{
	static const int root[4] = { RT_CH_XPOS, RT_CH_YPOS, RT_CH_ZPOS, RT_CH_ZROT };
	static const int z[1] = { RT_CH_ZROT };
	static const int x[1] = { RT_CH_XROT };

	memset(s, 0, sizeof *s);
	s->njoints = 3;
	s->nchannels = 6;
	s->joints[0] = make_joint(4, root);
	s->joints[1] = make_joint(1, z);
	s->joints[2] = make_joint(1, x);
	strcpy(s->joints[0].name, "root");
	strcpy(s->joints[1].name, "a");
	strcpy(s->joints[2].name, "b");
	rt_v3set(s->joints[0].offset, 100, 100, 100); /* replaced by channels */
	s->joints[1].parent = 0;
	rt_v3set(s->joints[1].offset, 1, 0, 0);
	s->joints[1].chan_base = 4;
	s->joints[2].parent = 1;
	rt_v3set(s->joints[2].offset, 1, 0, 0);
	s->joints[2].chan_base = 5;
	s->joints[2].has_end = 1;
	rt_v3set(s->joints[2].end_offset, 0, 2, 0);
}

static void test_fk_chain(void **state)
{
	rt_skeleton *s = malloc(sizeof *s);
	double frame[6] = { 1, 2, 3, 90, 90, 90 };
	double pos[3][3], rot[3][4], end[3][3], q[4], r[4];

	(void)state;
	assert_non_null(s);
	chain(s);
	rt_skel_fk(s, frame, pos, rot, end);
	/* root at its channels, rotated 90 about Z */
	assert_vnear(pos[0], 1, 2, 3, 0);
	/* a: root + Rz90 (1,0,0) = (1,3,3), global Rz180 */
	assert_vnear(pos[1], 1, 3, 3, 1e-15);
	/* b: a + Rz180 (1,0,0) = (0,3,3), global Rz180 Rx90 */
	assert_vnear(pos[2], 0, 3, 3, 1e-15);
	/* end: b + Rz180 Rx90 (0,2,0) = b + Rz180 (0,0,2) = (0,3,5) */
	assert_vnear(end[2], 0, 3, 5, 1e-15);
	/* joints without an End Site report their own position */
	assert_vnear(end[0], 1, 2, 3, 0);
	axis_q(q, 2, 180);
	axis_q(r, 0, 90);
	rt_qmul(q, q, r);
	assert_qnear(rot[2], q, 1e-15);

	/* any output may be NULL */
	memset(end, 0, sizeof end);
	rt_skel_fk(s, frame, NULL, NULL, end);
	assert_vnear(end[2], 0, 3, 5, 1e-15);
	rt_skel_fk(s, frame, NULL, rot, NULL);
	assert_qnear(rot[2], q, 1e-15);

	/* rest pose: offsets straight out along X (root keeps its OFFSET) */
	rt_skel_fk(s, NULL, pos, NULL, end);
	assert_vnear(pos[0], 100, 100, 100, 0);
	assert_vnear(pos[2], 102, 100, 100, 0);
	assert_vnear(end[2], 102, 102, 100, 0);
	free(s);
}

/* On a real file without position channels below the root, FK keeps every
 * bone at its OFFSET length in every frame. */
static void test_fk_bone_lengths(void **state)
{
	rt_bvh b;
	rt_err err;
	double pos[RT_MAX_JOINTS][3], end[RT_MAX_JOINTS][3];
	int f, i;

	(void)state;
	assert_int_equal(rt_bvh_load(RT_TEST_DATA "/cmu-3dsmax_131_01-short.bvh", &b, &err), 0);
	for (f = 0; f < b.nframes; f += 10) {
		rt_skel_fk(&b.skel, b.motion + (size_t)f * b.skel.nchannels, pos, NULL, end);
		for (i = 0; i < b.skel.njoints; i++) {
			const rt_joint *j = &b.skel.joints[i];
			if (j->parent >= 0) {
				double d = rt_v3dist(pos[i], pos[j->parent]);
				assert_true(fabs(d - rt_v3norm(j->offset)) < 1e-9);
			}
			if (j->has_end) {
				double d = rt_v3dist(end[i], pos[i]);
				assert_true(fabs(d - rt_v3norm(j->end_offset)) < 1e-9);
			}
		}
		/* the root sits at its position channels */
		assert_vnear(pos[0], b.motion[(size_t)f * b.skel.nchannels],
			     b.motion[(size_t)f * b.skel.nchannels + 1],
			     b.motion[(size_t)f * b.skel.nchannels + 2], 0);
	}
	rt_bvh_free(&b);
}

/* ---- Euler encoding -------------------------------------------------- */

static const int orders[6][3] = {
	{ RT_CH_XROT, RT_CH_YROT, RT_CH_ZROT }, { RT_CH_XROT, RT_CH_ZROT, RT_CH_YROT },
	{ RT_CH_YROT, RT_CH_XROT, RT_CH_ZROT }, { RT_CH_YROT, RT_CH_ZROT, RT_CH_XROT },
	{ RT_CH_ZROT, RT_CH_XROT, RT_CH_YROT }, { RT_CH_ZROT, RT_CH_YROT, RT_CH_XROT },
};

/* encode q on j, decode it with rt_joint_local, compare */
static void euler_round_trip(const rt_joint *j, const double q[4], double tol)
{
	double frame[12], t[3], r[4];
	int k;

	for (k = 0; k < 12; k++)
		frame[k] = 1234.5; /* sentinel for position channels */
	rt_joint_set_rotation(j, q, frame);
	for (k = 0; k < j->nchan; k++) {
		double v = frame[j->chan_base + k];
		assert_true(isfinite(v));
		if (j->chan[k] <= RT_CH_ZPOS)
			assert_true(v == 1234.5); /* untouched */
		else
			assert_true(v >= -180 && v <= 180);
	}
	rt_joint_local(j, frame, t, r);
	assert_qnear(r, q, tol);
}

static void test_euler_random(void **state)
{
	int o, n;

	(void)state;
	for (o = 0; o < 6; o++) {
		rt_joint j = make_joint(3, orders[o]);
		for (n = 0; n < 5000; n++) {
			double q[4];
			random_quat(q);
			euler_round_trip(&j, q, 1e-14);
		}
	}
}

/* Gimbal lock: the middle angle at or near +-90 degrees. */
static void test_euler_gimbal(void **state)
{
	static const double mid[] = { 90, -90, 90 - 1e-12, -90 + 1e-12, 90 - 1e-7, -90 + 1e-7,
				      90 - 1e-4, 90 + 1e-9, -90 - 1e-9, 89.999, 0, 180 };
	int o, m, n, k;

	(void)state;
	for (o = 0; o < 6; o++) {
		rt_joint j = make_joint(3, orders[o]);
		for (m = 0; m < (int)(sizeof mid / sizeof mid[0]); m++) {
			for (n = 0; n < 200; n++) {
				double ang[3] = { 360 * srand1(), mid[m], 360 * srand1() };
				double q[4], r[4];
				if (n == 0)
					ang[0] = ang[2] = 0;
				if (n == 1)
					ang[0] = -ang[2];
				rt_qident(q);
				for (k = 0; k < 3; k++) {
					axis_q(r, orders[o][k] - RT_CH_XROT, ang[k]);
					rt_qmul(q, q, r);
				}
				euler_round_trip(&j, q, 1e-14);
			}
		}
	}
}

static void test_euler_six_channels(void **state)
{
	/* Bandai layout: positions first, then ZXY; and an interleaved one */
	static const int bandai[6] = { RT_CH_XPOS, RT_CH_YPOS, RT_CH_ZPOS,
				       RT_CH_ZROT, RT_CH_XROT, RT_CH_YROT };
	static const int mixed[6] = { RT_CH_YROT, RT_CH_XPOS, RT_CH_XROT,
				      RT_CH_YPOS, RT_CH_ZROT, RT_CH_ZPOS };
	rt_joint a = make_joint(6, bandai), b = make_joint(6, mixed);
	int n;

	(void)state;
	a.chan_base = 3;
	b.chan_base = 5;
	for (n = 0; n < 500; n++) {
		double q[4];
		random_quat(q);
		euler_round_trip(&a, q, 1e-14);
		euler_round_trip(&b, q, 1e-14);
	}
}

/* Exhaustive check that an encoding is the best one for its axes: no
 * small perturbation of the angles gets closer to q. */
static double closeness(const rt_joint *j, const double *frame, const double q[4])
{
	double t[3], r[4];

	rt_joint_local(j, frame, t, r);
	return fabs(r[0] * q[0] + r[1] * q[1] + r[2] * q[2] + r[3] * q[3]);
}

static void test_euler_fewer_channels(void **state)
{
	static const int one[1] = { RT_CH_YROT };
	static const int two[2] = { RT_CH_ZROT, RT_CH_XROT };
	static const int two_b[2] = { RT_CH_XROT, RT_CH_YROT };
	static const int zzx[3] = { RT_CH_ZROT, RT_CH_ZROT, RT_CH_XROT };
	static const int xx[2] = { RT_CH_XROT, RT_CH_XROT };
	static const int posonly[3] = { RT_CH_XPOS, RT_CH_YPOS, RT_CH_ZPOS };
	const int *layouts[5] = { one, two, two_b, zzx, xx };
	int nl[5] = { 1, 2, 2, 3, 2 };
	int l, n, k, p;

	(void)state;
	for (l = 0; l < 5; l++) {
		rt_joint j = make_joint(nl[l], layouts[l]);
		/* representable rotations come back exactly */
		for (n = 0; n < 500; n++) {
			double q[4], r[4];
			rt_qident(q);
			for (k = 0; k < nl[l]; k++) {
				axis_q(r, layouts[l][k] - RT_CH_XROT, 360 * srand1());
				rt_qmul(q, q, r);
			}
			euler_round_trip(&j, q, 1e-13);
		}
		/* others are projected: locally optimal */
		for (n = 0; n < 300; n++) {
			double q[4], frame[3], best;
			random_quat(q);
			rt_joint_set_rotation(&j, q, frame);
			best = closeness(&j, frame, q);
			for (p = 0; p < 40; p++) {
				double f2[3] = { frame[0], frame[1], frame[2] };
				for (k = 0; k < nl[l]; k++)
					f2[k] += (p < 20 ? 1e-3 : 1) * 10 * srand1();
				assert_true(closeness(&j, f2, q) <= best + 1e-12);
			}
		}
	}

	/* no rotation channels: nothing written */
	{
		rt_joint j = make_joint(3, posonly);
		double frame[3] = { 7, 8, 9 }, q[4];
		random_quat(q);
		rt_joint_set_rotation(&j, q, frame);
		assert_true(frame[0] == 7 && frame[1] == 8 && frame[2] == 9);
	}
}

/* Proper Euler sequences (first axis = last, e.g. ZXZ) are exact too,
 * including the gimbal cases middle = 0 and 180, and so are layouts with
 * repeated or extra axes that can represent any rotation. */
static void test_euler_proper(void **state)
{
	static const int seq[][4] = {
		{ RT_CH_ZROT, RT_CH_XROT, RT_CH_ZROT }, { RT_CH_ZROT, RT_CH_YROT, RT_CH_ZROT },
		{ RT_CH_XROT, RT_CH_YROT, RT_CH_XROT }, { RT_CH_XROT, RT_CH_ZROT, RT_CH_XROT },
		{ RT_CH_YROT, RT_CH_XROT, RT_CH_YROT }, { RT_CH_YROT, RT_CH_ZROT, RT_CH_YROT },
	};
	static const double mid[] = { 0, 180, -180, 1e-9, 180 - 1e-9, 1e-5, 90, 33 };
	static const int odd[4] = { RT_CH_ZROT, RT_CH_ZROT, RT_CH_XROT, RT_CH_YROT };
	static const int odd2[4] = { RT_CH_XROT, RT_CH_YROT, RT_CH_ZROT, RT_CH_XROT };
	int o, n, k, m;

	(void)state;
	for (o = 0; o < 6; o++) {
		rt_joint j = make_joint(3, seq[o]);
		for (n = 0; n < 2000; n++) {
			double q[4];
			random_quat(q);
			euler_round_trip(&j, q, 1e-14);
		}
		for (m = 0; m < (int)(sizeof mid / sizeof mid[0]); m++) {
			for (n = 0; n < 100; n++) {
				double ang[3] = { 360 * srand1(), mid[m], 360 * srand1() };
				double q[4], r[4];
				rt_qident(q);
				for (k = 0; k < 3; k++) {
					axis_q(r, seq[o][k] - RT_CH_XROT, ang[k]);
					rt_qmul(q, q, r);
				}
				euler_round_trip(&j, q, 1e-14);
			}
		}
	}
	/* "Zrotation Zrotation Xrotation Yrotation" and "X Y Z X" can
	 * represent anything */
	{
		rt_joint j = make_joint(4, odd), j2 = make_joint(4, odd2);
		for (n = 0; n < 500; n++) {
			double q[4];
			random_quat(q);
			euler_round_trip(&j, q, 1e-14);
			euler_round_trip(&j2, q, 1e-14);
		}
	}
}

static void test_euler_no_nan(void **state)
{
	static const double bad[][4] = {
		{ NAN, 0, 0, 0 }, { INFINITY, 1, 0, 0 }, { 0, 0, 0, 0 }, { 1e-300, 0, 0, 1e-300 },
		{ 1e300, 1e300, 0, 0 }, { -1, 0, 0, 0 }, { 0, 1, 0, 0 }, { 0.5, 0.5, 0.5, 0.5 },
	};
	size_t i;
	int o, k;

	(void)state;
	for (o = 0; o < 6; o++) {
		rt_joint j = make_joint(3, orders[o]);
		for (i = 0; i < sizeof bad / sizeof bad[0]; i++) {
			double frame[3];
			rt_joint_set_rotation(&j, bad[i], frame);
			for (k = 0; k < 3; k++)
				assert_true(isfinite(frame[k]));
		}
	}
	/* non-unit input is normalised first */
	{
		rt_joint j = make_joint(3, orders[5]);
		double q[4], big[4];
		random_quat(q);
		for (k = 0; k < 4; k++)
			big[k] = 3 * q[k];
		double frame[3], t[3], r[4];
		rt_joint_set_rotation(&j, big, frame);
		rt_joint_local(&j, frame, t, r);
		assert_qnear(r, q, 1e-14);
	}
}

/* ---- rt_math --------------------------------------------------------- */

static void test_qfrom_to(void **state)
{
	int n;

	(void)state;
	for (n = 0; n < 1000; n++) {
		double a[3] = { srand1(), srand1(), srand1() }, b[3], q[4], o[3];
		double s = 0.1 + 3 * urand();
		if (n % 3 == 0) /* antiparallel */
			rt_v3scale(b, a, -s);
		else if (n % 3 == 1) /* parallel */
			rt_v3scale(b, a, s);
		else
			rt_v3set(b, srand1(), srand1(), srand1());
		rt_qfrom_to(q, a, b);
		rt_qrot(o, q, a);
		rt_v3normalize(o);
		rt_v3normalize(b);
		assert_vnear(o, b[0], b[1], b[2], 1e-12);
		assert_true(fabs(q[0] * q[0] + rt_v3dot(q + 1, q + 1) - 1) < 1e-12);
	}
	/* nearly antiparallel: still maps a onto b to rounding error */
	for (n = 0; n < 600; n++) {
		static const double eps[] = { 1e-3, 1e-6, 1e-9, 1e-12, 1e-15, 0.02 };
		double a[3] = { srand1(), srand1(), srand1() }, b[3], q[4], o[3];
		double e = eps[n % 6];
		rt_v3normalize(a);
		rt_v3set(b, -a[0] + e * srand1(), -a[1] + e * srand1(), -a[2] + e * srand1());
		rt_qfrom_to(q, a, b);
		rt_qrot(o, q, a);
		rt_v3normalize(b);
		assert_vnear(o, b[0], b[1], b[2], 1e-14);
	}
	/* exactly antiparallel: pi about an axis orthogonal to a */
	{
		double a[3] = { 0.3, -0.5, 0.8 }, b[3], q[4];
		rt_v3scale(b, a, -2);
		rt_qfrom_to(q, a, b);
		assert_true(fabs(q[0]) < 1e-15);
		assert_true(fabs(rt_v3dot(q + 1, a)) < 1e-15);
	}
	/* zero vectors give the identity */
	{
		double q[4], z[3] = { 0, 0, 0 }, x[3] = { 1, 0, 0 };
		rt_qfrom_to(q, z, x);
		assert_qnear(q, (double[4]){ 1, 0, 0, 0 }, 0);
	}
}

static void test_qslerp(void **state)
{
	double a[4], b[4], nb[4], o[4], h[4], r[4];
	int i;

	(void)state;
	axis_q(a, 2, 10);
	axis_q(b, 2, 70);
	for (i = 0; i < 4; i++)
		nb[i] = -b[i];
	rt_qslerp(o, a, b, 0);
	assert_qnear(o, a, 1e-15);
	rt_qslerp(o, a, b, 1);
	assert_qnear(o, b, 1e-15);
	axis_q(h, 2, 40);
	rt_qslerp(o, a, b, 0.5);
	assert_qnear(o, h, 1e-15);
	rt_qslerp(o, a, nb, 0.5); /* shortest path regardless of sign */
	assert_qnear(o, h, 1e-15);
	axis_q(h, 2, 25);
	rt_qslerp(o, a, b, 0.25);
	assert_qnear(o, h, 1e-15);
	/* nearly equal inputs */
	axis_q(r, 2, 10 + 1e-9);
	rt_qslerp(o, a, r, 0.5);
	assert_qnear(o, a, 1e-11);
}

static void test_mat_round_trip(void **state)
{
	int n, i;

	(void)state;
	for (n = 0; n < 2000; n++) {
		double q[4], m[9], back[4], v[3] = { srand1(), srand1(), srand1() }, a[3], b[3];
		random_quat(q);
		if (n < 4) { /* 180-degree turns exercise every Shepperd branch */
			q[0] = 0;
			rt_v3set(q + 1, n == 1, n == 2, n == 3);
			if (n == 0)
				rt_v3set(q + 1, 1, 1, 1);
			rt_qnormalize(q);
		}
		rt_qto_mat(m, q);
		rt_qrot(a, q, v);
		for (i = 0; i < 3; i++)
			b[i] = m[3 * i] * v[0] + m[3 * i + 1] * v[1] + m[3 * i + 2] * v[2];
		assert_vnear(a, b[0], b[1], b[2], 1e-14);
		rt_mat_to_q(back, m);
		assert_true(back[0] >= 0);
		assert_qnear(back, q, 1e-14);
	}
}

static void rotate_all(int n, const double q[4], const double (*a)[3], double (*b)[3])
{
	int i;

	for (i = 0; i < n; i++)
		rt_qrot(b[i], q, a[i]);
}

static void test_best_rotation(void **state)
{
	enum { N = 12 };
	double a[N][3], b[N][3], w[N], q[4], r[4];
	int n, i;

	(void)state;
	for (n = 0; n < 500; n++) {
		random_quat(q);
		for (i = 0; i < N; i++)
			rt_v3set(a[i], srand1(), srand1(), srand1());
		rotate_all(N, q, (const double(*)[3])a, b);
		assert_int_equal(rt_best_rotation(N, (const double(*)[3])a,
						  (const double(*)[3])b, NULL, r),
				 1);
		assert_qnear(r, q, 1e-12);

		/* weights: a wild outlier with weight 0 changes nothing */
		for (i = 0; i < N; i++)
			w[i] = 0.5 + urand();
		w[0] = 0;
		rt_v3set(b[0], 50, -40, 30);
		assert_int_equal(rt_best_rotation(N, (const double(*)[3])a,
						  (const double(*)[3])b, w, r),
				 1);
		assert_qnear(r, q, 1e-12);
	}

	/* a mirrored set: b = R (mirror a) is best fitted by a reflection */
	for (n = 0; n < 100; n++) {
		double m[N][3], e;
		random_quat(q);
		for (i = 0; i < N; i++) {
			rt_v3set(a[i], srand1(), srand1(), srand1());
			rt_v3set(m[i], -a[i][0], a[i][1], a[i][2]);
		}
		rotate_all(N, q, (const double(*)[3])m, b);
		assert_int_equal(rt_best_rotation(N, (const double(*)[3])a,
						  (const double(*)[3])b, NULL, r),
				 -1);
		e = r[0] * r[0] + r[1] * r[1] + r[2] * r[2] + r[3] * r[3];
		assert_true(fabs(e - 1) < 1e-12);
		assert_true(r[0] >= 0);
	}

	/* planar set: a rotation fits exactly, whatever the rounding */
	for (n = 0; n < 100; n++) {
		random_quat(q);
		for (i = 0; i < N; i++)
			rt_v3set(a[i], srand1(), srand1(), 0);
		rotate_all(N, q, (const double(*)[3])a, b);
		assert_int_equal(rt_best_rotation(N, (const double(*)[3])a,
						  (const double(*)[3])b, NULL, r),
				 1);
		assert_qnear(r, q, 1e-10);
	}

	/* nothing to fit: identity */
	assert_int_equal(rt_best_rotation(0, NULL, NULL, NULL, r), 1);
	assert_qnear(r, (double[4]){ 1, 0, 0, 0 }, 0);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_find_and_has_pos),
		cmocka_unit_test(test_local_positions),
		cmocka_unit_test(test_local_rotation_order),
		cmocka_unit_test(test_fk_chain),
		cmocka_unit_test(test_fk_bone_lengths),
		cmocka_unit_test(test_euler_random),
		cmocka_unit_test(test_euler_gimbal),
		cmocka_unit_test(test_euler_six_channels),
		cmocka_unit_test(test_euler_fewer_channels),
		cmocka_unit_test(test_euler_proper),
		cmocka_unit_test(test_euler_no_nan),
		cmocka_unit_test(test_qfrom_to),
		cmocka_unit_test(test_qslerp),
		cmocka_unit_test(test_mat_round_trip),
		cmocka_unit_test(test_best_rotation),
	};

	return cmocka_run_group_tests(tests, NULL, NULL);
}
