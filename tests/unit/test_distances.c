/* Distance input (a sensor suit): layouts, anchors, validation, the hold
 * time, and the quality figures of the README: from real takes, the
 * default 17-node suit with 5 mm noise and 10% dropout, the pose retargeted
 * from the distances against the pose retargeted from the true positions
 * of the same take (forearms 35% longer), mean joint error after a rigid
 * fit and, with 4 room anchors, without one.
 *
 * The CMU fixture is bundled; the Bandai takes are CC BY-NC and read from
 * the shared folder only: those cases skip when it is absent. */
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
#include "rt_sensor_model.h"
#include "rt_suit.h"
#include "rt_suit_eval.h"
#include "rt_track.h"

#define CMU_M 0.056444 /* metres per CMU unit */

static void load(const char *path, rt_bvh *b)
{
	rt_err err;
	if (access(path, R_OK) != 0) {
		print_message("%s not available, skipped\n", path);
		skip();
	}
	assert_int_equal(rt_bvh_load(path, b, &err), 0);
}

static void rig_scaled(const rt_bvh *b, const char *scale, rt_rig *rig)
{
	rt_err err;
	rt_skeleton tgt = b->skel;
	if (scale)
		assert_true(rt_skel_scale_arg(&tgt, scale, &err) > 0);
	int map[RT_MAX_JOINTS];
	for (int j = 0; j < RT_MAX_JOINTS; j++)
		map[j] = j;
	assert_int_equal(rt_rig_build(rig, &b->skel, &tgt, map, &err), 0);
}

/* ---------------------------------------------------------------- layouts */

static void test_default_layouts(void **state)
{
	(void)state;
	static const struct {
		const char *file;
		int nodes;
	} cases[] = {
		{RT_TEST_DATA "/cmu-mb_13_29-short.bvh", 17},
		{RT_TEST_DATA "/cmu-3dsmax_131_01-short.bvh", 17},
		{RT_TEST_DATA "/cmu-daz-scaled_60_01-short.bvh", 15}, /* no toes */
	};
	for (size_t i = 0; i < sizeof cases / sizeof cases[0]; i++) {
		rt_skeleton s;
		rt_err err;
		rt_suit suit;
		assert_int_equal(rt_bvh_load_skeleton(cases[i].file, &s, &err), 0);
		assert_int_equal(rt_suit_layout(&suit, &s, "default", &err), 0);
		assert_int_equal(suit.nnodes, cases[i].nodes);
		assert_int_equal(suit.npairs, cases[i].nodes * (cases[i].nodes - 1) / 2);
		/* every node a distinct joint */
		for (int a = 0; a < suit.nnodes; a++)
			for (int b = a + 1; b < suit.nnodes; b++)
				assert_int_not_equal(suit.node_joint[a], suit.node_joint[b]);
	}
	/* MotionBuilder's LeftShoulder is the collar: the shoulder node is
	 * LeftArm there, 3ds Max's LeftShoulder (its upper arm) */
	rt_skeleton mb, mx;
	rt_err err;
	rt_suit s1, s2;
	assert_int_equal(rt_bvh_load_skeleton(RT_TEST_DATA "/cmu-mb_13_29-short.bvh", &mb, &err), 0);
	assert_int_equal(rt_bvh_load_skeleton(RT_TEST_DATA "/cmu-3dsmax_131_01-short.bvh", &mx, &err), 0);
	assert_int_equal(rt_suit_layout(&s1, &mb, "default", &err), 0);
	assert_int_equal(rt_suit_layout(&s2, &mx, "default", &err), 0);
	assert_true(rt_suit_node_of(&s1, rt_skel_find(&mb, "LeftArm")) >= 0);
	assert_true(rt_suit_node_of(&s1, rt_skel_find(&mb, "LeftShoulder")) < 0);
	assert_true(rt_suit_node_of(&s2, rt_skel_find(&mx, "LeftShoulder")) >= 0);
}

static void test_layout_specs(void **state)
{
	(void)state;
	rt_skeleton s;
	rt_err err;
	rt_suit suit;
	assert_int_equal(rt_bvh_load_skeleton(RT_TEST_DATA "/cmu-mb_13_29-short.bvh", &s, &err), 0);
	assert_int_equal(rt_suit_layout(&suit, &s, "Hips, Head,LeftHand,RightHand", &err), 0);
	assert_int_equal(suit.nnodes, 4);
	assert_int_equal(suit.npairs, 6);

	assert_int_equal(rt_suit_layout(&suit, &s, "Hips,Nose", &err), RT_ERR_PARSE);
	assert_non_null(strstr(err.msg, "Nose"));
	assert_int_equal(rt_suit_layout(&suit, &s, "Hips", &err), RT_ERR_PARSE);
	assert_int_equal(rt_suit_layout(&suit, &s, "", &err), RT_ERR_PARSE);

	/* a file of pairs: only those are measured */
	char path[] = "/tmp/rt_suit_XXXXXX";
	int fd = mkstemp(path);
	assert_true(fd >= 0);
	FILE *f = fdopen(fd, "w");
	fprintf(f, "# two pairs\nLeftHand Head\n\nRightHand  Head # comment\n");
	fclose(f);
	char spec[64];
	snprintf(spec, sizeof spec, "@%s", path);
	assert_int_equal(rt_suit_layout(&suit, &s, spec, &err), 0);
	assert_int_equal(suit.nnodes, 3);
	assert_int_equal(suit.npairs, 2);
	/* a file of nodes: every pair */
	f = fopen(path, "w");
	fprintf(f, "Hips\nHead\nLeftFoot\n");
	fclose(f);
	assert_int_equal(rt_suit_layout(&suit, &s, spec, &err), 0);
	assert_int_equal(suit.npairs, 3);
	/* errors name the line */
	f = fopen(path, "w");
	fprintf(f, "Hips\nHead LeftFoot RightFoot\n");
	fclose(f);
	assert_int_equal(rt_suit_layout(&suit, &s, spec, &err), RT_ERR_PARSE);
	assert_non_null(strstr(err.msg, ":2:"));
	unlink(path);
	assert_int_equal(rt_suit_layout(&suit, &s, spec, &err), RT_ERR_IO);
}

static void test_anchor_specs(void **state)
{
	(void)state;
	rt_suit s;
	rt_err err;
	memset(&s, 0, sizeof s);
	assert_int_equal(rt_suit_anchors(&s, "default", 100, &err), 0);
	assert_int_equal(s.nanchors, 4);
	assert_true(fabs(s.anchor[0][0] + 300) < 1e-9); /* metres -> cm */
	assert_int_equal(rt_suit_anchors(&s, "0,2,0; 1,0.5,-1", 1, &err), 0);
	assert_int_equal(s.nanchors, 2);
	assert_true(fabs(s.anchor[1][2] + 1) < 1e-12);
	assert_int_equal(rt_suit_anchors(&s, "0,2", 1, &err), RT_ERR_PARSE);
	assert_int_equal(rt_suit_anchors(&s, "0,2,0 1,2,3", 1, &err), RT_ERR_PARSE);
	assert_int_equal(rt_suit_anchors(&s, "nan,0,0", 1, &err), RT_ERR_PARSE);
	assert_int_equal(rt_suit_anchors(&s, "0,0,0", 0, &err), RT_ERR_INVALID);
}

static void test_simulator(void **state)
{
	(void)state;
	rt_bvh b;
	rt_err err;
	load(RT_TEST_DATA "/cmu-mb_13_29-short.bvh", &b);
	rt_suit suit;
	assert_int_equal(rt_suit_layout(&suit, &b.skel, "default", &err), 0);
	assert_int_equal(rt_suit_anchors(&suit, "default", 1 / CMU_M, &err), 0);
	double pos[RT_MAX_JOINTS][3];
	rt_skel_fk(&b.skel, b.motion, pos, NULL, NULL);
	rt_dist_meas m[RT_SUIT_MAX_MEAS];
	rt_suit_rng g;
	rt_suit_rng_seed(&g, 7);
	/* no noise, no dropout: the true distances, every pair and range */
	int n = rt_suit_measure(&suit, (const double(*)[3])pos, 0, 0, &g, m, RT_SUIT_MAX_MEAS);
	assert_int_equal(n, suit.npairs + 4 * suit.nnodes);
	assert_true(fabs(m[0].d - rt_v3dist(pos[m[0].a], pos[m[0].b])) < 1e-12);
	assert_true(RT_IS_ANCHOR_NODE(m[n - 1].b));
	/* noise has the asked spread, dropout the asked rate */
	double s2 = 0;
	long kept = 0, total = 0;
	for (int rep = 0; rep < 200; rep++) {
		int k = rt_suit_measure(&suit, (const double(*)[3])pos, 0.1, 0.1, &g, m,
					RT_SUIT_MAX_MEAS);
		total += suit.npairs + 4 * suit.nnodes;
		kept += k;
		for (int i = 0; i < k; i++) {
			double t = RT_IS_ANCHOR_NODE(m[i].b)
					   ? rt_v3dist(pos[m[i].a], suit.anchor[RT_ANCHOR_INDEX(m[i].b)])
					   : rt_v3dist(pos[m[i].a], pos[m[i].b]);
			s2 += (m[i].d - t) * (m[i].d - t);
		}
	}
	double sd = sqrt(s2 / (double)kept), rate = 1 - (double)kept / (double)total;
	print_message("simulated noise sd %.4f (0.1), dropout %.3f (0.1)\n", sd, rate);
	assert_true(fabs(sd - 0.1) < 0.005);
	assert_true(fabs(rate - 0.1) < 0.01);
	/* reproducible */
	rt_suit_rng g1, g2;
	rt_suit_rng_seed(&g1, 42);
	rt_suit_rng_seed(&g2, 42);
	for (int i = 0; i < 100; i++)
		assert_true(rt_suit_rng_gauss(&g1) == rt_suit_rng_gauss(&g2));
	rt_bvh_free(&b);
}

/* ------------------------------------------------------------- validation */

static void test_refused_batches(void **state)
{
	(void)state;
	rt_bvh b;
	rt_err err;
	load(RT_TEST_DATA "/cmu-mb_13_29-short.bvh", &b);
	rt_rig rig;
	rig_scaled(&b, NULL, &rig);
	rt_retargeter r;
	rt_retarget_opts o;
	rt_retarget_opts_default(&o);
	o.budget_ms = 0;
	assert_int_equal(rt_retargeter_init(&r, &rig, &o, &err), 0);
	int head = rt_skel_find(&b.skel, "Head"), hand = rt_skel_find(&b.skel, "LeftHand");
	const rt_dist_meas good = {head, hand, 20, 1};
	const struct {
		rt_dist_meas m;
		const char *why;
	} bad[] = {
		{{-1, hand, 20, 1}, "not a joint"},
		{{head, b.skel.njoints, 20, 1}, "not a joint"},
		{{head, RT_ANCHOR_NODE(0), 20, 1}, "anchor 0 is not configured"},
		{{head, head, 0, 1}, "to itself"},
		{{head, hand, NAN, 1}, "distance"},
		{{head, hand, -1, 1}, "distance"},
		{{head, hand, INFINITY, 1}, "distance"},
		{{head, hand, 20, 1.5}, "confidence"},
		{{head, hand, 20, NAN}, "confidence"},
	};
	double *out = calloc((size_t)rig.tgt.nchannels, sizeof(double));
	rt_frame_stats st;
	for (size_t i = 0; i < sizeof bad / sizeof bad[0]; i++) {
		rt_dist_meas batch[2] = {good, bad[i].m};
		assert_int_equal(rt_retarget_dist_update(&r, batch, 2, 0, &err), RT_ERR_INVALID);
		assert_non_null(strstr(err.msg, "measurement 1"));
		assert_non_null(strstr(err.msg, bad[i].why));
	}
	/* nothing of the refused batches was taken in */
	assert_int_equal(rt_retarget_dist_solve(&r, 0, out, &st), 0);
	assert_int_equal(st.pairs_measured, 0);
	/* the good one alone is; a bone pair and a pair on one point are not */
	int hips = rt_skel_find(&b.skel, "Hips"), lhj = rt_skel_find(&b.skel, "LHipJoint");
	int lul = rt_skel_find(&b.skel, "LeftUpLeg");
	rt_dist_meas ok[3] = {good, {hips, lhj, 0, 1}, {lhj, lul, 2, 1}};
	assert_int_equal(rt_retarget_dist_update(&r, ok, 3, 0, &err), 0);
	assert_int_equal(rt_retarget_dist_solve(&r, 0, out, &st), 0);
	assert_int_equal(st.pairs_measured, 1);
	for (int c = 0; c < rig.tgt.nchannels; c++)
		assert_true(isfinite(out[c]));
	/* anchors: configured ones are taken, bad coordinates refused */
	double an[2][3] = {{0, 40, 0}, {50, 5, 0}};
	assert_int_equal(rt_retargeter_set_anchors(&r, 2, (const double(*)[3])an, &err), 0);
	rt_dist_meas ar = {head, RT_ANCHOR_NODE(1), 60, 1};
	assert_int_equal(rt_retarget_dist_update(&r, &ar, 1, 0, &err), 0);
	an[0][1] = NAN;
	assert_int_equal(rt_retargeter_set_anchors(&r, 2, (const double(*)[3])an, &err), RT_ERR_INVALID);
	assert_int_equal(rt_retargeter_set_anchors(&r, RT_MAX_ANCHORS + 1, (const double(*)[3])an, &err),
			 RT_ERR_INVALID);
	free(out);
	rt_retargeter_free(&r);
	rt_rig_free(&rig);
	rt_bvh_free(&b);
}

static void test_hold(void **state)
{
	(void)state;
	rt_bvh b;
	rt_err err;
	load(RT_TEST_DATA "/cmu-mb_13_29-short.bvh", &b);
	rt_rig rig;
	rig_scaled(&b, NULL, &rig);
	rt_retargeter r;
	rt_retarget_opts o;
	rt_retarget_opts_default(&o);
	o.budget_ms = 0;
	o.hold_ms = 50;
	assert_int_equal(rt_retargeter_init(&r, &rig, &o, &err), 0);
	rt_suit suit;
	assert_int_equal(rt_suit_layout(&suit, &b.skel, "default", &err), 0);
	double pos[RT_MAX_JOINTS][3];
	rt_skel_fk(&b.skel, b.motion + b.skel.nchannels, pos, NULL, NULL);
	rt_dist_meas m[RT_SUIT_MAX_MEAS];
	rt_suit_rng g;
	rt_suit_rng_seed(&g, 1);
	int n = rt_suit_measure(&suit, (const double(*)[3])pos, 0, 0, &g, m, RT_SUIT_MAX_MEAS);
	double *out = calloc((size_t)rig.tgt.nchannels, sizeof(double));
	rt_frame_stats st;
	assert_int_equal(rt_retarget_distances(&r, m, n, 0, out, &st, &err), 0);
	int all = st.pairs_measured;
	assert_true(all > 100);
	/* nothing new for 50 ms: all held; past it: all dropped out */
	assert_int_equal(rt_retarget_dist_solve(&r, 50000000, out, &st), 0);
	assert_int_equal(st.pairs_measured, all);
	assert_int_equal(rt_retarget_dist_solve(&r, 50000001, out, &st), 0);
	assert_int_equal(st.pairs_measured, 0);
	/* half of them again */
	assert_int_equal(rt_retarget_distances(&r, m, n / 2, 60000000, out, &st, &err), 0);
	assert_true(st.pairs_measured > 0 && st.pairs_measured < all);
	free(out);
	rt_retargeter_free(&r);
	rt_rig_free(&rig);
	rt_bvh_free(&b);
}


/* ------------------------------------------------------ temporal model */

/* One distance track (rt_track.h) as rt_dist.c runs it, on a synthetic
 * signal at 120 Hz with N(0, 1 cm^2) noise: a ramp is followed without
 * lag, a still value is smoothed, and a sudden move is caught at once. */
static void test_track(void **state)
{
	(void)state;
	const double dt = 1.0 / 120, sig = 0.01, q = 4; /* q: 1 x (2 m)^2 */
	rt_suit_rng g;
	rt_suit_rng_seed(&g, 5);
	rt_track t;
	/* a ramp at 0.5 m/s */
	double e = 0, zr = 0;
	for (int i = 0; i < 240; i++) {
		double truth = 0.5 * i * dt, z = truth + sig * rt_suit_rng_gauss(&g);
		if (i == 0)
			rt_track_start(&t, z, sig * sig, 4);
		else
			rt_track_step(&t, dt, q, 1, z, sig * sig);
		if (i >= 120) {
			e += (t.x - truth) / 120;
			zr += fabs(z - truth) / 120;
		}
	}
	print_message("track: ramp: mean error %.2f mm (raw %.2f mm), rate %.3f m/s\n", 1e3 * e,
		      1e3 * zr, t.v);
	/* no lag: the mean error (signed) is noise, not a delay of 0.5 m/s */
	assert_true(fabs(e) < 0.002);
	assert_true(fabs(t.v - 0.5) < 0.1);
	/* still, then a jump of 20 cm */
	double acc_x = 0, acc_z = 0, x1 = 0, x2 = 0, z1 = 0, z2 = 0;
	rt_track_start(&t, 0, sig * sig, 4);
	int caught = -1;
	for (int i = 1; i < 400; i++) {
		double truth = i < 300 ? 0 : 0.2, z = truth + sig * rt_suit_rng_gauss(&g);
		rt_track_step(&t, dt, q, 1, z, sig * sig);
		if (i >= 100 && i < 300) {
			acc_x += fabs(t.x - 2 * x1 + x2);
			acc_z += fabs(z - 2 * z1 + z2);
		}
		if (i >= 300 && caught < 0 && fabs(t.x - 0.2) < 3 * sig)
			caught = i - 300;
		x2 = x1;
		x1 = t.x;
		z2 = z1;
		z1 = z;
	}
	print_message("track: at rest, second difference %.3f of the raw one's; a 20 cm jump "
		      "within 3 sigma after %d frames\n",
		      acc_x / acc_z, caught);
	assert_true(acc_x / acc_z < 0.4); /* measured 0.275 */
	assert_true(caught >= 0 && caught <= 2);
	/* quickselect */
	double a[] = {5, 1, 4, 1, 5, 9, 2, 6, 5, 3};
	assert_true(rt_track_select(a, 10, 0) == 1 && rt_track_select(a, 10, 4) == 4 &&
		    rt_track_select(a, 10, 9) == 9);
}

/* The UWB model: deterministic from the seed; bodies block links and
 * make them longer, never shorter beyond the noise; dropouts come in
 * bursts. */
static void test_uwb(void **state)
{
	(void)state;
	rt_bvh b;
	rt_err err;
	load(RT_TEST_DATA "/cmu-mb_13_29-short.bvh", &b);
	rt_suit suit;
	assert_int_equal(rt_suit_layout(&suit, &b.skel, "default", &err), 0);
	rt_noise_spec ns = {RT_NOISE_UWB, 0, 0.05, 1 / CMU_M, b.frame_time, 11};
	static rt_sensor m1, m2, m3;
	assert_int_equal(rt_sensor_init(&m1, &suit, &b.skel, &ns, &err), 0);
	assert_int_equal(rt_sensor_init(&m2, &suit, &b.skel, &ns, &err), 0);
	ns.seed = 12;
	assert_int_equal(rt_sensor_init(&m3, &suit, &b.skel, &ns, &err), 0);
	static rt_dist_meas a[RT_SUIT_MAX_MEAS], c[RT_SUIT_MAX_MEAS], d[RT_SUIT_MAX_MEAS];
	double pos[RT_MAX_JOINTS][3];
	int same = 1, differ = 0, runs = 0, longest = 0;
	int run[RT_SUIT_MAX_NODES] = {0};
	double err_sum = 0, err_n = 0, big = 0;
	for (int f = 0; f < b.nframes; f++) {
		rt_skel_fk(&b.skel, b.motion + (size_t)f * b.skel.nchannels, pos, NULL, NULL);
		int n1 = rt_sensor_measure(&m1, &suit, (const double(*)[3])pos, a, RT_SUIT_MAX_MEAS);
		int n2 = rt_sensor_measure(&m2, &suit, (const double(*)[3])pos, c, RT_SUIT_MAX_MEAS);
		int n3 = rt_sensor_measure(&m3, &suit, (const double(*)[3])pos, d, RT_SUIT_MAX_MEAS);
		same &= n1 == n2 && !memcmp(a, c, sizeof a[0] * (size_t)n1);
		differ |= n1 != n3 || memcmp(a, d, sizeof a[0] * (size_t)n1);
		int seen[RT_SUIT_MAX_NODES] = {0};
		for (int i = 0; i < n1; i++) {
			double e = (a[i].d - rt_v3dist(pos[a[i].a], pos[a[i].b])) * CMU_M;
			err_sum += e;
			err_n++;
			big += e > 0.09; /* past 3 sigma of the noisiest link */
			seen[rt_suit_node_of(&suit, a[i].a)] = seen[rt_suit_node_of(&suit, a[i].b)] = 1;
		}
		for (int k = 0; k < suit.nnodes; k++) {
			if (!seen[k]) {
				run[k]++;
				continue;
			}
			if (run[k] >= 5)
				runs++;
			longest = run[k] > longest ? run[k] : longest;
			run[k] = 0;
		}
	}
	print_message("uwb: mean error %+.1f mm, %.1f%% past 9 cm, %.1f%% of links blocked; %d "
		      "bursts of 5 frames or more (the longest %d) with every link of a node lost\n",
		      1e3 * err_sum / err_n, 100 * big / err_n,
		      100.0 * (double)m1.blocked / (b.nframes * suit.npairs), runs, longest);
	assert_true(same && differ);
	assert_true(err_sum / err_n > 0.005); /* biased long: measured +63 mm */
	assert_true(big / err_n > 0.01 && big / err_n < 0.5); /* measured 24% */
	assert_true(runs >= 2); /* measured 5, the longest 50 frames */
	/* gauss through the same interface is rt_suit_measure */
	rt_noise_spec gs = {RT_NOISE_GAUSS, 0.1, 0.1, 1 / CMU_M, b.frame_time, 3};
	assert_int_equal(rt_sensor_init(&m1, &suit, &b.skel, &gs, &err), 0);
	rt_suit_rng g;
	rt_suit_rng_seed(&g, 3);
	int n1 = rt_sensor_measure(&m1, &suit, (const double(*)[3])pos, a, RT_SUIT_MAX_MEAS);
	int n2 = rt_suit_measure(&suit, (const double(*)[3])pos, 0.1, 0.1, &g, c, RT_SUIT_MAX_MEAS);
	assert_true(n1 == n2 && !memcmp(a, c, sizeof a[0] * (size_t)n1));
	rt_noise_kind k;
	assert_int_equal(rt_noise_kind_parse("uwb", &k, &err), 0);
	assert_int_equal(k, RT_NOISE_UWB);
	assert_int_equal(rt_noise_kind_parse("laser", &k, &err), RT_ERR_PARSE);
	rt_bvh_free(&b);
}

/* ---------------------------------------------------------------- quality */

static void quality(const char *path, const char *scale, double metres_per_unit,
		    double max_aligned, double max_anchored, double max_jitter)
{
	rt_bvh b;
	rt_err err;
	load(path, &b);
	rt_rig rig;
	rig_scaled(&b, scale, &rig);
	rt_retarget_opts o;
	rt_retarget_opts_default(&o);
	o.budget_ms = 0; /* no wall clock in tests */
	rt_suit suit;
	assert_int_equal(rt_suit_layout(&suit, &b.skel, "default", &err), 0);
	rt_suit_eval e, ea;
	const double sigma = 0.005 / metres_per_unit;
	assert_int_equal(rt_suit_evaluate(&rig, &o, &suit, b.motion, b.nframes, b.frame_time,
					  sigma, 0.1, 1, metres_per_unit, &e, &err),
			 0);
	assert_int_equal(rt_suit_anchors(&suit, "default", 1 / metres_per_unit, &err), 0);
	assert_int_equal(rt_suit_evaluate(&rig, &o, &suit, b.motion, b.nframes, b.frame_time,
					  sigma, 0.1, 1, metres_per_unit, &ea, &err),
			 0);
	print_message("%s: %ld frames, %d nodes; mean joint error %.4f m after a rigid fit "
		      "(p95 %.4f); with 4 anchors %.4f m without a fit (p95 %.4f), %ld of %ld "
		      "frames placed by them\n",
		      path, e.frames, suit.nnodes, e.aligned_mean, e.aligned_p95,
		      ea.unaligned_mean, ea.unaligned_p95, ea.anchored_frames, ea.frames);
	print_message("  against the position input: jitter ratio %.2f (anchored %.2f), lag %.2f "
		      "frames, %ld mirrored-limb frames after a rigid fit\n",
		      e.jitter_ratio, ea.jitter_ratio, e.latency_frames, e.mirrored_frames);
	assert_true(e.aligned_mean <= max_aligned);
	assert_true(ea.unaligned_mean <= max_anchored);
	/* the temporal model's delay is at most a frame (the goal;
	 * measured 0-0.25), and it smooths: a jitter ratio against the
	 * position input below max_jitter */
	assert_true(e.latency_frames <= 1.0);
	assert_true(e.jitter_ratio <= max_jitter);
	assert_true(ea.anchored_frames >= ea.frames - 5);
	/* without anchors the body frame stays put: the root never leaves
	 * the neighbourhood of the origin (distances cannot see walking) */
	assert_true(e.anchored_frames == 0);
	rt_rig_free(&rig);
	rt_bvh_free(&b);
}

static void test_quality_cmu(void **state)
{
	(void)state;
	quality(RT_TEST_DATA "/cmu-mb_13_29-short.bvh", "*ForeArm=1.35", CMU_M, 0.02, 0.03,
		6.0 /* measured 4.5; before the temporal model 13 */);
}

static void test_quality_slash(void **state)
{
	(void)state;
	quality(RT_SHARED_MOCAP "/dataset-1_slash_normal_001.bvh", "LowerArm_*=1.35", 0.01, 0.02,
		0.03, 6.0 /* measured 4.4; before 7.5 */);
}

static void test_quality_walk(void **state)
{
	(void)state;
	quality(RT_SHARED_MOCAP "/dataset-1_walk_normal_001.bvh", "LowerArm_*=1.35", 0.01, 0.02,
		0.03, 3.5 /* measured 2.6; before 3.9 */);
}

static void test_quality_kick(void **state)
{
	(void)state;
	quality(RT_SHARED_MOCAP "/dataset-1_kick_normal_001.bvh", "LowerArm_*=1.35", 0.01, 0.02,
		0.03, 2.0 /* measured 1.50; before 2.25 */);
}

/* The body frame without anchors: continuous (no spin, no mirror): the
 * rigid motion between consecutive output frames stays small. */
static void test_body_frame(void **state)
{
	(void)state;
	rt_bvh b;
	rt_err err;
	load(RT_TEST_DATA "/cmu-mb_13_29-short.bvh", &b);
	rt_rig rig;
	rig_scaled(&b, "*ForeArm=1.35", &rig);
	rt_retargeter r;
	rt_retarget_opts o;
	rt_retarget_opts_default(&o);
	o.budget_ms = 0;
	assert_int_equal(rt_retargeter_init(&r, &rig, &o, &err), 0);
	rt_suit suit;
	assert_int_equal(rt_suit_layout(&suit, &b.skel, "default", &err), 0);
	rt_suit_rng g;
	rt_suit_rng_seed(&g, 3);
	double *out = calloc((size_t)rig.tgt.nchannels, sizeof(double));
	double pos[RT_MAX_JOINTS][3], prev[RT_MAX_JOINTS][3], cur[RT_MAX_JOINTS][3];
	rt_dist_meas m[RT_SUIT_MAX_MEAS];
	double worst = 0, far = 0;
	const int nj = rig.tgt.njoints;
	for (int f = 0; f < b.nframes; f++) {
		rt_skel_fk(&b.skel, b.motion + (size_t)f * b.skel.nchannels, pos, NULL, NULL);
		int n = rt_suit_measure(&suit, (const double(*)[3])pos, 0.005 / CMU_M, 0.1, &g, m,
					RT_SUIT_MAX_MEAS);
		rt_frame_stats st;
		assert_int_equal(rt_retarget_distances(&r, m, n, (int64_t)f * 8333333, out, &st, &err), 0);
		rt_skel_fk(&rig.tgt, out, cur, NULL, NULL);
		far = fmax(far, rt_v3norm(cur[0]) * CMU_M);
		if (f > 1) {
			/* the best rotation from the previous frame's joints onto
			 * this one's (both centred) */
			double a[RT_MAX_JOINTS][3], c[RT_MAX_JOINTS][3], ca[3] = {0}, cc[3] = {0}, q[4];
			for (int j = 0; j < nj; j++)
				for (int i = 0; i < 3; i++) {
					ca[i] += prev[j][i] / nj;
					cc[i] += cur[j][i] / nj;
				}
			for (int j = 0; j < nj; j++)
				for (int i = 0; i < 3; i++) {
					a[j][i] = prev[j][i] - ca[i];
					c[j][i] = cur[j][i] - cc[i];
				}
			int det = rt_best_rotation(nj, (const double(*)[3])a, (const double(*)[3])c, NULL, q);
			assert_true(det > 0); /* never better as a mirror image */
			double ang = 2 * acos(fmin(1, fabs(q[0]))) * 180 / M_PI;
			worst = fmax(worst, ang);
		}
		memcpy(prev, cur, sizeof prev);
	}
	print_message("body frame: largest frame-to-frame rotation %.2f deg, root within %.2f m of the origin\n",
		      worst, far);
	/* 120 Hz: a real body turns a few degrees a frame at most */
	assert_true(worst < 10);
	assert_true(far < 0.5);
	free(out);
	rt_retargeter_free(&r);
	rt_rig_free(&rig);
	rt_bvh_free(&b);
}


/* Frames a daemon does not solve: the same noiseless measurements of CMU
 * 13_29 at 120 Hz solved every frame (as the offline tool does), and
 * with frames lost (4%), replaced by the next one before their solve
 * (an overrun, 16%) and half their pairs missing (10%: held), the frame
 * indices given. The solved frames' poses must be the clean ones up to
 * the motion the missing measurements carry; the temporal model stepping
 * once a solve instead (no indices) is measured beside it. Indices given
 * with no frame skipped change nothing. */
static double skipped_run(const rt_bvh *b, const rt_rig *rig, const rt_suit *suit, int faults,
			  int indices, double (*ref)[RT_MAX_JOINTS][3], int *nsolved)
{
	rt_err err;
	rt_retargeter r;
	rt_retarget_opts o;
	rt_retarget_opts_default(&o);
	o.budget_ms = 0;
	assert_int_equal(rt_retargeter_init(&r, rig, &o, &err), 0);
	assert_int_equal(rt_retargeter_set_frame_time(&r, b->frame_time, &err), 0);
	double *out = calloc((size_t)rig->tgt.nchannels, sizeof(double));
	double pos[RT_MAX_JOINTS][3], cur[RT_MAX_JOINTS][3];
	rt_dist_meas m[RT_SUIT_MAX_MEAS];
	rt_suit_rng g, fr;
	rt_suit_rng_seed(&g, 7);
	rt_suit_rng_seed(&fr, 99);
	double sum = 0;
	int ns = 0;
	const int nj = rig->tgt.njoints;
	for (int f = 0; f < b->nframes; f++) {
		rt_skel_fk(&b->skel, b->motion + (size_t)f * b->skel.nchannels, pos, NULL, NULL);
		int n = rt_suit_measure(suit, (const double(*)[3])pos, 0, 0, &g, m, RT_SUIT_MAX_MEAS);
		double u = rt_suit_rng_uniform(&fr);
		int lost = faults && f > 2 && u < 0.04, overrun = faults && f > 2 && !lost && u < 0.20,
		    half = faults && f > 2 && u >= 0.20 && u < 0.30;
		if (lost)
			continue;
		if (indices)
			rt_retargeter_set_frame_index(&r, 1000 + f);
		assert_int_equal(
		    rt_retarget_dist_update(&r, m, half ? n / 2 : n, (int64_t)f * 8333333, &err), 0);
		if (overrun && f + 1 < b->nframes)
			continue;
		rt_frame_stats st;
		assert_int_equal(rt_retarget_dist_solve(&r, (int64_t)f * 8333333, out, &st), 0);
		rt_skel_fk(&rig->tgt, out, cur, NULL, NULL);
		if (!faults && !indices) {
			memcpy(ref[f], cur, sizeof cur);
			continue;
		}
		double e = 0;
		for (int j = 0; j < nj; j++) {
			double d[3];
			rt_v3sub(d, cur[j], ref[f][j]);
			e += rt_v3norm(d) / nj;
		}
		sum += e;
		ns++;
	}
	free(out);
	rt_retargeter_free(&r);
	*nsolved = ns;
	return ns ? sum / ns * CMU_M : 0;
}

static void test_skipped_frames(void **state)
{
	(void)state;
	rt_bvh b;
	rt_err err;
	load(RT_TEST_DATA "/cmu-mb_13_29-short.bvh", &b);
	rt_rig rig;
	rig_scaled(&b, "*ForeArm=1.35", &rig);
	rt_suit suit;
	assert_int_equal(rt_suit_layout(&suit, &b.skel, "default", &err), 0);
	double (*ref)[RT_MAX_JOINTS][3] = calloc((size_t)b.nframes, sizeof *ref);
	int n0, n1, n2, n3;
	skipped_run(&b, &rig, &suit, 0, 0, ref, &n0);
	double same = skipped_run(&b, &rig, &suit, 0, 1, ref, &n1);
	double with = skipped_run(&b, &rig, &suit, 1, 1, ref, &n2);
	double without = skipped_run(&b, &rig, &suit, 1, 0, ref, &n3);
	print_message("skipped frames: indices, none skipped %.4f mm over %d frames; frames lost, "
		      "overrun, half measured: %.2f mm over %d frames (without the indices %.2f mm)\n",
		      1e3 * same, n1, 1e3 * with, n2, 1e3 * without);
	assert_int_equal(n1, b.nframes);
	assert_true(n2 > b.nframes * 7 / 10 && n2 < b.nframes * 9 / 10);
	assert_true(same == 0);
	/* measured 3.42 mm (4.42 without the indices: the filters one step a
	 * solve) */
	assert_true(with <= 4.0e-3);
	assert_true(with < 0.9 * without);
	free(ref);
	rt_rig_free(&rig);
	rt_bvh_free(&b);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_default_layouts), cmocka_unit_test(test_layout_specs),
		cmocka_unit_test(test_anchor_specs),	cmocka_unit_test(test_simulator),
		cmocka_unit_test(test_refused_batches), cmocka_unit_test(test_hold),
		cmocka_unit_test(test_quality_cmu),	cmocka_unit_test(test_quality_slash),
		cmocka_unit_test(test_quality_walk),	cmocka_unit_test(test_quality_kick),
		cmocka_unit_test(test_body_frame),	cmocka_unit_test(test_track),
		cmocka_unit_test(test_uwb), cmocka_unit_test(test_skipped_frames),
	};
	return cmocka_run_group_tests(tests, NULL, NULL);
}
