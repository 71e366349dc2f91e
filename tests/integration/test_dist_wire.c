/* Distance streams over loopback, with the tests' own protocol
 * implementation (rdt.c; the suit simulated by rt_suit.h from the CMU
 * take's forward kinematics). In each scenario clean streams alongside
 * must keep being served, and the daemon's counters must say what
 * happened.
 *
 *   served      a suit with 4 anchors (5 mm noise, 10% dropout), the same
 *               suit on the same take announced Z up, a suit without
 *               anchors (no noise) and the take as positions: every frame
 *               of every stream in and out; the Z-up stream's poses are the
 *               Y-up one's in Z-up axes (anchors and axes converted as
 *               positions are); the poses from distances are those from
 *               positions up to the distance solve's error (a loose bound:
 *               test_dist_cli.sh checks the daemon against the core
 *               in-process, and the core's own tests its quality)
 *   hostile     bad node ids (past 128, past the anchors, past the announced
 *               joints, an End Site joint), NaN, negative, confidence > 1,
 *               an anchor not announced, an oversized datagram, part counts
 *               that disagree, duplicate and late parts, positions to a
 *               distance stream and distances to a position stream, a wrong
 *               skeleton hash: each dropped and counted by its reason, the
 *               stream itself and the clean ones go on
 *   lossy       10% of a suit's datagrams dropped, duplicated, reordered:
 *               parts lost still give poses (frames solved with parts
 *               missing are counted), close to the clean suit's
 *   session     a new session may change the input kind
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "rdt.h"
#include "rt_math.h"

static const char *exe, *data;
static char bvh[1024];

#define CMU_M 0.056444 /* metres per CMU unit */

static long long C(rdt_daemon *d, const char *stream, const char *key)
{
	char k[160];
	snprintf(k, sizeof k, "stream.%s.%s", stream, key);
	return rdt_counter(d, k);
}

/* "stream.S.input distances" in the counters */
static int input_is(rdt_daemon *d, const char *stream, const char *kind)
{
	char *t = rdt_control(d, "counters"), want[160];
	snprintf(want, sizeof want, "stream.%s.input %s\n", stream, kind);
	int ok = t && strstr(t, want);
	free(t);
	return ok;
}

/* A stream was served: every frame sent taken in, every one published
 * that was not replaced by a newer one before it could be solved
 * (overrun: a loaded machine decides it, so counted, not capped), nothing
 * dropped for any other reason, and the subscriber got every pose
 * published. */
static void served(rdt_daemon *d, rdt_sub *u, const char *stream, long sent, const char *what)
{
	long long in = C(d, stream, "frames_in"), out = C(d, stream, "frames_out"),
		  ov = C(d, stream, "drop.overrun");
	rdt_sstream *st = rdt_sub_stream(u, stream);
	long got = st ? st->poses : 0;
	rdt_note("%s: %s: %ld sent, %lld in, %lld out, %lld overrun, %ld received", what, stream,
		 sent, in, out, ov, got);
	RDT_CHECK(in == sent && out + ov == in && out > 0,
		  "%s: %s in %lld out %lld overrun %lld of %ld", what, stream, in, out, ov, sent);
	RDT_CHECK(got == out, "%s: the subscriber got %ld of %s's %lld poses", what, got, stream,
		  out);
	static const char *const r[] = {"late",   "duplicate",     "incomplete", "stale_session",
					"joints", "not_announced", "no_rig",     "solve",
					"input",  "parts",         "dist_node",  "dist_refused"};
	for (size_t i = 0; i < sizeof r / sizeof r[0]; i++) {
		char k[64];
		snprintf(k, sizeof k, "drop.%s", r[i]);
		long long v = C(d, stream, k);
		RDT_CHECK(v == 0, "%s: %s dropped %lld as %s", what, stream, v, r[i]);
	}
}

/* Mean joint distance (metres) between the poses two streams got for the
 * same sequences, from sequence `from` on: as they are, or after the best
 * rigid motion of b's onto a's (rotation without reflection); the number
 * of frames compared in *n. */
static double pose_err(const rdt_sstream *a, const rdt_sstream *b, int from, int aligned, int *n)
{
	double sum = 0;
	*n = 0;
	for (int f = from; f < RDT_MAX_FRAMES; f++) {
		if (!a->got[f] || !b->got[f])
			continue;
		const int nj = a->njoints;
		double ca[3] = {0, 0, 0}, cb[3] = {0, 0, 0}, q[4] = {1, 0, 0, 0};
		double pa[RTW_MAX_JOINTS][3], pb[RTW_MAX_JOINTS][3];
		for (int j = 0; j < nj; j++)
			for (int k = 0; k < 3; k++) {
				pa[j][k] = a->pos[f][j][k];
				pb[j][k] = b->pos[f][j][k];
				if (aligned) {
					ca[k] += pa[j][k] / nj;
					cb[k] += pb[j][k] / nj;
				}
			}
		for (int j = 0; j < nj; j++)
			for (int k = 0; k < 3; k++) {
				pa[j][k] -= ca[k];
				pb[j][k] -= cb[k];
			}
		if (aligned)
			rt_best_rotation(nj, (const double(*)[3])pb, (const double(*)[3])pa, NULL,
					 q);
		double e = 0;
		for (int j = 0; j < nj; j++) {
			double v[3];
			rt_qrot(v, q, pb[j]);
			e += rt_v3dist(v, pa[j]);
		}
		sum += e / nj * CMU_M;
		(*n)++;
	}
	return *n ? sum / *n : INFINITY;
}

static int start(rdt_daemon *d, rdt_sub *u)
{
	/* a generous budget: what is computed, not how fast (rdt.h) */
	const char *args[] = {"--budget-ms", "1000", NULL};
	if (rdt_daemon_start(d, exe, args))
		return -1;
	rdt_sub_open(u, d->port, NULL, 0, 0);
	rdt_sub_pump(u, 100);
	return 0;
}

static void stop(rdt_daemon *d, rdt_sub *u, const char *what)
{
	rdt_sub_close(u, 1);
	int rc = rdt_daemon_stop(d);
	RDT_CHECK(rc == 0, "%s: retargetd exit status %d", what, rc);
}

static int suit_open(rdt_sender *s, const char *name, int port, rt_suit *u, const char *anchors)
{
	rt_err err;
	if (rdt_sender_open(s, bvh, name, port))
		return -1;
	if (rt_suit_layout(u, &s->bvh.skel, "default", &err) ||
	    (anchors && rt_suit_anchors(u, anchors, 1 / CMU_M, &err))) {
		fprintf(stderr, "%s\n", err.msg);
		return -1;
	}
	return 0;
}

/* ------------------------------------------------------------ served */

static void scenario_served(void)
{
	rdt_daemon d;
	rdt_sub u;
	if (start(&d, &u)) {
		RDT_CHECK(0, "served: start");
		return;
	}
	static rdt_sender sd, sz, sn, sp;
	static rt_suit ud, un;
	if (suit_open(&sd, "D", d.port, &ud, "default") ||
	    suit_open(&sz, "Z", d.port, &ud, "default") || suit_open(&sn, "N", d.port, &un, NULL) ||
	    rdt_sender_open(&sp, bvh, "P", d.port)) {
		RDT_CHECK(0, "served: senders");
		return;
	}
	rdt_sender_to_zup(&sz);
	rdt_sender_suit_anchors(&sd, &ud);
	rdt_sender_suit_anchors(&sz, &ud);
	rdt_sender_announce(&sn);
	rdt_sender_announce(&sp);
	rdt_sub_pump(&u, 200);
	rt_suit_rng gd, gz, gn;
	rt_suit_rng_seed(&gd, 7);
	rt_suit_rng_seed(&gz, 7); /* Z measures exactly what D does */
	rt_suit_rng_seed(&gn, 7);
	const double sigma = 0.005 / CMU_M;
	const int nf = sd.bvh.nframes;
	for (int f = 0; f < nf; f++) {
		rdt_sender_suit(&sd, &ud, f, sigma, 0.1, &gd, (uint64_t)f, NULL, NULL);
		rdt_sender_suit(&sz, &ud, f, sigma, 0.1, &gz, (uint64_t)f, NULL, NULL);
		rdt_sender_suit(&sn, &un, f, 0, 0, &gn, (uint64_t)f, NULL, NULL);
		rdt_sender_frame(&sp, f, (uint64_t)f, rdt_now_ns(), NULL, NULL);
		rdt_sub_pump(&u, 8); /* the take's 120 Hz: four streams to solve */
	}
	rdt_sub_pump(&u, 300);
	served(&d, &u, "D", nf, "served");
	served(&d, &u, "Z", nf, "served");
	served(&d, &u, "N", nf, "served");
	served(&d, &u, "P", nf, "served");
	RDT_CHECK(input_is(&d, "D", "distances") && input_is(&d, "N", "distances") &&
		      input_is(&d, "P", "positions"),
		  "served: input kinds");
	RDT_CHECK(C(&d, "D", "anchors") == 4 && C(&d, "N", "anchors") == 0, "served: anchors");
	RDT_CHECK(C(&d, "D", "anchored") == 1 && C(&d, "Z", "anchored") == 1 &&
		      C(&d, "N", "anchored") == 0,
		  "served: the anchored streams are placed in the room, the other is not");
	/* a part arrives per datagram; a frame of 204 measurements less 10%
	 * is two parts */
	long long parts = C(&d, "D", "dist_parts"), pairs = C(&d, "D", "dist_pairs");
	RDT_CHECK(parts == 2 * nf && pairs > 204 * nf * 85 / 100 && pairs < 204 * nf * 95 / 100 &&
		      C(&d, "D", "dist_partial") == 0,
		  "served: D: %lld parts, %lld pairs", parts, pairs);

	rdt_sstream *D = rdt_sub_stream(&u, "D"), *Z = rdt_sub_stream(&u, "Z"),
		    *N = rdt_sub_stream(&u, "N"), *P = rdt_sub_stream(&u, "P");
	RDT_CHECK(D && Z && N && P && D->target.have && Z->target.have,
		  "served: poses and target skeletons of every stream");
	if (!(D && Z && N && P))
		goto out;
	/* the target skeleton is the one positions get */
	RDT_CHECK(D->target.hash == P->target.hash && D->target.njoints == P->target.njoints,
		  "served: D's target skeleton is P's");
	/* Z up: the Y-up stream's poses in Z-up axes, (x, y, z) -> (x, -z, y),
	 * on every frame both solved with the same history (a frame one of
	 * them lost to an overrun gives it another warm start from then on:
	 * a noisy solve may then end elsewhere, measured up to 12 cm; the
	 * cold first frames overrun most, so there may be none), and the
	 * frames after to a mean of 1 cm */
	double zw = 0, zlate = 0;
	int zn = 0, zl = 0, same = 1;
	for (int f = 0; f < nf; f++) {
		if (!D->got[f] || !Z->got[f]) {
			same &= D->got[f] == Z->got[f];
			continue;
		}
		if (!same) {
			double e = 0;
			for (int j = 0; j < Z->njoints; j++) {
				const float *a = D->pos[f][j], *b = Z->pos[f][j];
				e += sqrt(pow(b[0] - a[0], 2) + pow(b[1] + a[2], 2) +
					  pow(b[2] - a[1], 2));
			}
			zlate += e / Z->njoints;
			zl++;
			continue;
		}
		zn++;
		double fw = 0;
		for (int j = 0; j < Z->njoints; j++) {
			const float *a = D->pos[f][j], *b = Z->pos[f][j];
			fw = fmax(fw, fabs(b[0] - a[0]) + fabs(b[1] + a[2]) + fabs(b[2] - a[1]));
		}
		if (getenv("RDT_VERBOSE"))
			rdt_note("served: frame %d: Z vs D %.3g mm; root D %g %g %g Z %g %g %g", f,
				 1e3 * fw * CMU_M, D->pos[f][0][0], D->pos[f][0][1],
				 D->pos[f][0][2], Z->pos[f][0][0], Z->pos[f][0][1],
				 Z->pos[f][0][2]);
		zw = fmax(zw, fw);
	}
	rdt_note("served: Z up vs Y up: %d poses with the same history, max %.3g mm; %d after, "
		 "mean %.3g mm",
		 zn, 1e3 * zw * CMU_M, zl, zl ? 1e3 * zlate / zl * CMU_M : 0.0);
	RDT_CHECK(zn + zl >= nf / 2 && zw * CMU_M <= 1e-3 &&
			  (!zl || zlate / zl * CMU_M <= 0.01),
		  "served: the Z-up stream is not the Y-up one in Z-up axes (%.3g m; %.3g m mean "
		  "after a frame only one of them solved)",
		  zw * CMU_M, zl ? zlate / zl * CMU_M : 0.0);
	/* against positions, from frame 2 on (CMU's T-pose reference frame
	 * and the jump out of it are cuts) */
	int n1, n2, n3;
	double room = pose_err(P, D, 2, 0, &n1), al = pose_err(P, D, 2, 1, &n2),
	       nal = pose_err(P, N, 2, 1, &n3);
	rdt_note("served: vs positions: anchored suit %.1f mm in the room, %.1f mm aligned; no "
		 "anchors, no noise %.1f mm aligned (mean joint error, %d/%d/%d frames)",
		 1e3 * room, 1e3 * al, 1e3 * nal, n1, n2, n3);
	RDT_CHECK(room <= 0.15 && al <= 0.15 && nal <= 0.15,
		  "served: poses from distances far from those from positions");
out:
	rdt_sender_close(&sd);
	rdt_sender_close(&sz);
	rdt_sender_close(&sn);
	rdt_sender_close(&sp);
	stop(&d, &u, "served");
}

/* ----------------------------------------------------------- hostile */

/* One part, encoded by hand (the client library refuses all of this). */
static void send_one(rdt_sender *s, uint64_t seq, uint32_t part, uint32_t parts, const uint32_t *a,
		     const uint32_t *b, const float *dd, const float *c, int n, uint32_t hash)
{
	Retargetd__V1__DistanceFrame df = RETARGETD__V1__DISTANCE_FRAME__INIT;
	df.stream = s->stream;
	df.session = s->session;
	df.sequence = seq;
	df.skeleton_hash = hash;
	df.part = part;
	df.parts = parts;
	df.n_node_a = df.n_node_b = df.n_distance = df.n_confidence = (size_t)n;
	df.node_a = (uint32_t *)a;
	df.node_b = (uint32_t *)b;
	df.distance = (float *)dd;
	df.confidence = (float *)c;
	rtw_packet p;
	rtw_packet_init(&p);
	p.body_case = RETARGETD__V1__PACKET__BODY_DISTANCES;
	p.distances = &df;
	static uint8_t buf[16384];
	size_t len = protobuf_c_message_get_packed_size(&p.base);
	protobuf_c_message_pack(&p.base, buf);
	rdt_sender_send_raw(s, buf, len);
}

static void scenario_hostile(void)
{
	rdt_daemon d;
	rdt_sub u;
	if (start(&d, &u)) {
		RDT_CHECK(0, "hostile: start");
		return;
	}
	static rdt_sender sh, sd, sp, sq;
	static rt_suit uh, ud;
	if (suit_open(&sh, "H", d.port, &uh, "0,1,0;2,1,0") ||
	    suit_open(&sd, "D", d.port, &ud, "default") || rdt_sender_open(&sp, bvh, "P", d.port) ||
	    rdt_sender_open(&sq, bvh, "Q", d.port)) {
		RDT_CHECK(0, "hostile: senders");
		return;
	}
	rdt_sender_suit_anchors(&sh, &uh); /* 2 anchors */
	rdt_sender_suit_anchors(&sd, &ud);
	rdt_sender_announce(&sp);
	rdt_sender_announce(&sq);
	rdt_sub_pump(&u, 200);
	rt_suit_rng gh, gd;
	rt_suit_rng_seed(&gh, 3);
	rt_suit_rng_seed(&gd, 4);
	int end_site = -1; /* an announced End Site joint of H */
	for (int j = 0; j < sh.nann; j++) {
		size_t l = strlen(sh.names[j]);
		if (j >= sh.bvh.skel.njoints && l > 4 && !strcmp(sh.names[j] + l - 4, "_end"))
			end_site = j;
	}
	RDT_CHECK(end_site > 0, "hostile: the take has End Sites");

	/* the clean frames: H (a part of its own), D, P, Q every tick */
	long sent = 0;
	uint64_t qh = 0;
	long long bad0[4] = {rdt_counter(&d, "bad.range"), rdt_counter(&d, "bad.nonfinite"),
			     rdt_counter(&d, "bad.size"), rdt_counter(&d, "bad.unannounced")};
	const int nf = sd.bvh.nframes;
	uint32_t a[400], b[400];
	float dd[400], c[400];
	for (int i = 0; i < 400; i++) {
		a[i] = (uint32_t)(i % 20);
		b[i] = (uint32_t)(i % 20 + 1);
		dd[i] = 10;
		c[i] = 1;
	}
	for (int f = 0; f < nf; f++, sent++) {
		rdt_sender_suit(&sd, &ud, f, 0, 0, &gd, (uint64_t)f, NULL, NULL);
		rdt_sender_frame(&sp, f, (uint64_t)f, rdt_now_ns(), NULL, NULL);
		rdt_sender_frame(&sq, f, (uint64_t)f, rdt_now_ns(), NULL, NULL);
		if (f % 10 == 0)
			rdt_sender_suit(&sh, &uh, f, 0, 0, &gh, qh++, NULL, NULL);
		const uint32_t h = sh.hash;
		switch (f) {
		case 20: /* decode: node_a past 128 */
			a[3] = 200;
			send_one(&sh, qh++, 0, 1, a, b, dd, c, 8, h);
			a[3] = 3;
			break;
		case 22: /* decode: node_b past the anchors */
			b[3] = RTW_ANCHOR_NODE + RTW_MAX_ANCHORS;
			send_one(&sh, qh++, 0, 1, a, b, dd, c, 8, h);
			b[3] = 4;
			break;
		case 24: /* decode: NaN */
			dd[2] = NAN;
			send_one(&sh, qh++, 0, 1, a, b, dd, c, 8, h);
			dd[2] = 10;
			break;
		case 26: /* decode: negative */
			dd[2] = -1;
			send_one(&sh, qh++, 0, 1, a, b, dd, c, 8, h);
			dd[2] = 10;
			break;
		case 28: /* decode: confidence > 1 */
			c[2] = 1.5f;
			send_one(&sh, qh++, 0, 1, a, b, dd, c, 8, h);
			c[2] = 1;
			break;
		case 30: /* decode: oversized (400 pairs in one datagram) */
			send_one(&sh, qh++, 0, 1, a, b, dd, c, 400, h);
			break;
		case 32: /* stream: a node past the announced joints */
			a[3] = (uint32_t)sh.nann;
			send_one(&sh, qh++, 0, 1, a, b, dd, c, 8, h);
			a[3] = 3;
			break;
		case 34: /* stream: an End Site joint */
			b[3] = (uint32_t)end_site;
			send_one(&sh, qh++, 0, 1, a, b, dd, c, 8, h);
			b[3] = 4;
			break;
		case 36: /* retargeter: an anchor not announced (2 are) */
			b[3] = RTW_ANCHOR_NODE + 5;
			send_one(&sh, qh++, 0, 1, a, b, dd, c, 8, h);
			b[3] = 4;
			break;
		case 38: /* part counts that disagree: 0 of 2, then 1 of 3 */
			send_one(&sh, qh, 0, 2, a, b, dd, c, 8, h);
			send_one(&sh, qh, 1, 3, a, b, dd, c, 8, h);
			/* a duplicate part, then the frame's last part */
			send_one(&sh, qh, 0, 2, a, b, dd, c, 8, h);
			send_one(&sh, qh, 1, 2, a, b, dd, c, 8, h);
			qh++;
			/* a late part of an older frame */
			send_one(&sh, qh - 3, 0, 1, a, b, dd, c, 8, h);
			break;
		case 40: /* positions to a distance stream */
			rdt_sender_frame(&sh, 0, qh++, rdt_now_ns(), NULL, NULL);
			break;
		case 42: /* distances to a position stream */
			send_one(&sq, (uint64_t)f, 0, 1, a, b, dd, c, 8, sq.hash);
			break;
		case 44: /* another skeleton hash: not announced */
			send_one(&sh, qh++, 0, 1, a, b, dd, c, 8, h ^ 1);
			break;
		case 46: { /* a stream nobody announced */
			char keep[RTW_MAX_NAME + 1];
			memcpy(keep, sh.stream, sizeof keep);
			snprintf(sh.stream, sizeof sh.stream, "ghost");
			send_one(&sh, 1, 0, 1, a, b, dd, c, 8, h);
			memcpy(sh.stream, keep, sizeof keep);
			break;
		}
		}
		rdt_sender_poll(&sh);
		rdt_sub_pump(&u, 4);
	}
	rdt_sub_pump(&u, 300);

	long long rng = rdt_counter(&d, "bad.range") - bad0[0],
		  nonf = rdt_counter(&d, "bad.nonfinite") - bad0[1],
		  size = rdt_counter(&d, "bad.size") - bad0[2],
		  unann = rdt_counter(&d, "bad.unannounced") - bad0[3];
	rdt_note(
		"hostile: before a stream: range %lld, nonfinite %lld, size %lld, unannounced %lld",
	    rng, nonf, size, unann);
	RDT_CHECK(rng == 4 && nonf == 1 && size == 1 && unann == 1,
		  "hostile: decode refusals miscounted");
	long long node = C(&d, "H", "drop.dist_node"), refused = C(&d, "H", "drop.dist_refused"),
		  parts = C(&d, "H", "drop.parts"), dup = C(&d, "H", "drop.duplicate"),
		  late = C(&d, "H", "drop.late"), input = C(&d, "H", "drop.input"),
		  qinput = C(&d, "Q", "drop.input"), na = C(&d, "H", "drop.not_announced");
	rdt_note("hostile: H: dist_node %lld, dist_refused %lld, parts %lld, duplicate %lld, late "
		 "%lld, input %lld, not_announced %lld; Q: input %lld",
		 node, refused, parts, dup, late, input, na, qinput);
	RDT_CHECK(node == 2 && refused == 1 && parts == 1 && dup == 1 && late == 1 && input == 1 &&
		      na == 1 && qinput == 1,
		  "hostile: stream drops miscounted");
	/* H goes on: its clean frames (1 in 10, and the frame of seq 38 made of
	 * two good parts) were all solved */
	rdt_sstream *H = rdt_sub_stream(&u, "H");
	long long hin = C(&d, "H", "frames_in"), hout = C(&d, "H", "frames_out");
	RDT_CHECK(hin == (nf + 9) / 10 + 1 && hout + C(&d, "H", "drop.overrun") == hin && H &&
		      H->poses == hout,
		  "hostile: H in %lld out %lld", hin, hout);
	RDT_CHECK(input_is(&d, "H", "distances") && input_is(&d, "Q", "positions"),
		  "hostile: input kinds");
	/* Q's positions were not disturbed by the distances sent to it */
	long long qin = C(&d, "Q", "frames_in"), qout = C(&d, "Q", "frames_out");
	RDT_CHECK(qin == nf && qout + C(&d, "Q", "drop.overrun") == qin, "hostile: Q %lld/%lld",
		  qin, qout);
	served(&d, &u, "D", sent, "hostile");
	served(&d, &u, "P", sent, "hostile");
	rdt_sender_close(&sh);
	rdt_sender_close(&sd);
	rdt_sender_close(&sp);
	rdt_sender_close(&sq);
	stop(&d, &u, "hostile");
}

/* ------------------------------------------------------------- lossy */

static void scenario_lossy(void)
{
	rdt_daemon d;
	rdt_sub u;
	if (start(&d, &u)) {
		RDT_CHECK(0, "lossy: start");
		return;
	}
	static rdt_sender sl, sd;
	static rt_suit ul, ud;
	if (suit_open(&sl, "L", d.port, &ul, "default") ||
	    suit_open(&sd, "D", d.port, &ud, "default")) {
		RDT_CHECK(0, "lossy: senders");
		return;
	}
	rdt_sender_suit_anchors(&sl, &ul);
	rdt_sender_suit_anchors(&sd, &ud);
	rdt_sub_pump(&u, 200);
	rt_suit_rng gl, gd;
	rt_suit_rng_seed(&gl, 11);
	rt_suit_rng_seed(&gd, 11); /* the same measurements: L is D with losses */
	rdt_faulty fl = {.s = &sl, .seed = 42};
	const int nf = sd.bvh.nframes;
	for (int f = 0; f < nf; f++) {
		rdt_sender_suit(&sl, &ul, f, 0, 0, &gl, (uint64_t)f, rdt_emit_faulty, &fl);
		rdt_sender_suit(&sd, &ud, f, 0, 0, &gd, (uint64_t)f, NULL, NULL);
		/* the take's 120 Hz: at twice that a sanitized build on a
		 * loaded machine overran the clean stream by 14% */
		rdt_sub_pump(&u, 8);
	}
	/* the frame held back last goes out with nothing behind it */
	if (fl.held_len)
		rdt_sender_send_raw(&sl, fl.held, fl.held_len);
	rdt_sub_pump(&u, 300);
	long long in = C(&d, "L", "frames_in"), out = C(&d, "L", "frames_out"),
		  ov = C(&d, "L", "drop.overrun"), partial = C(&d, "L", "dist_partial"),
		  dup = C(&d, "L", "drop.duplicate"), late = C(&d, "L", "drop.late"),
		  lost = C(&d, "L", "lost");
	rdt_sstream *L = rdt_sub_stream(&u, "L"), *D = rdt_sub_stream(&u, "D");
	rdt_note("lossy: L: %d frames, %d datagrams dropped, %d duplicated, %d reordered; daemon: "
		 "in %lld, out %lld, overrun %lld, solved with parts missing %lld, duplicate %lld, "
		 "late %lld, lost %lld",
		 nf, fl.dropped, fl.duplicated, fl.reordered, in, out, ov, partial, dup, late,
		 lost);
	/* a frame is lost only when both its parts are; the others are solved
	 * (a frame with a part lost when the next frame begins) */
	RDT_CHECK(in == out + ov && L && L->poses == out, "lossy: L in %lld out %lld overrun %lld",
		  in, out, ov);
	RDT_CHECK(in >= nf * 8 / 10 && partial > 0 && dup > 0,
		  "lossy: parts lost must still give poses");
	if (L && D) {
		int n;
		double e = pose_err(D, L, 2, 0, &n);
		rdt_note("lossy: L vs the clean D: %.2f mm mean joint error over %d frames",
			 1e3 * e, n);
		/* the pairs of a lost part keep their values of the frame
		 * before (8 ms at 120 Hz): the pose is the clean one up to
		 * that motion */
		RDT_CHECK(n >= nf / 2 && e <= 0.02, "lossy: L far from D (%.1f mm)", 1e3 * e);
	}
	served(&d, &u, "D", nf, "lossy");
	rdt_sender_close(&sl);
	rdt_sender_close(&sd);
	stop(&d, &u, "lossy");
}

/* ----------------------------------------------------------- session */

static void scenario_session(void)
{
	rdt_daemon d;
	rdt_sub u;
	if (start(&d, &u)) {
		RDT_CHECK(0, "session: start");
		return;
	}
	static rdt_sender s;
	static rt_suit su;
	if (suit_open(&s, "S", d.port, &su, NULL)) {
		RDT_CHECK(0, "session: sender");
		return;
	}
	rdt_sender_announce(&s);
	rdt_sub_pump(&u, 100);
	rt_suit_rng g;
	rt_suit_rng_seed(&g, 5);
	for (int f = 0; f < 10; f++) {
		rdt_sender_suit(&s, &su, f, 0, 0, &g, (uint64_t)f, NULL, NULL);
		rdt_sub_pump(&u, 4);
	}
	RDT_CHECK(input_is(&d, "S", "distances"), "session: distances first");
	/* a restarted sender that sends positions */
	s.session ^= 0x1111;
	rdt_sender_announce(&s);
	rdt_sub_pump(&u, 50);
	for (int f = 0; f < 10; f++) {
		rdt_sender_frame(&s, f, (uint64_t)f, rdt_now_ns(), NULL, NULL);
		rdt_sub_pump(&u, 4);
	}
	rdt_sender_suit(&s, &su, 10, 0, 0, &g, 10, NULL, NULL);
	rdt_sub_pump(&u, 100);
	RDT_CHECK(input_is(&d, "S", "positions") && C(&d, "S", "frames_in") == 20 &&
		      C(&d, "S", "drop.input") == 1 && C(&d, "S", "sessions") == 1,
		  "session: a new session takes positions, then refuses distances");
	rdt_sender_close(&s);
	stop(&d, &u, "session");
}

int main(int argc, char **argv)
{
	if (argc < 3) {
		fprintf(stderr, "usage: %s RETARGETD DATA_DIR\n", argv[0]);
		return 2;
	}
	exe = argv[1];
	data = argv[2];
	snprintf(bvh, sizeof bvh, "%s/cmu-mb_13_29-short.bvh", data);
	const char *only = getenv("RDT_ONLY");
	if (!only || strstr(only, "served"))
		scenario_served();
	if (!only || strstr(only, "hostile"))
		scenario_hostile();
	if (!only || strstr(only, "lossy"))
		scenario_lossy();
	if (!only || strstr(only, "session"))
		scenario_session();
	if (rdt_failures)
		fprintf(stderr, "%d failures\n", rdt_failures);
	return rdt_failures ? 1 : 0;
}
