/* Streams fed from inside the daemon (rd_stream_local*, for sensor
 * devices), in-process: a daemon is initialised on a free loopback port and
 * driven by hand (its receive handler and solver called here, no event
 * loop), with a real subscriber on a socket.
 *
 *   - a local stream of a simulated suit with anchors and the same suit
 *     over UDP (the same measurements, the same skeleton as the wire
 *     carries it) give the same poses; the local skeleton has the hash a
 *     UDP sender would announce; a frame given in two batches is one pose
 *   - refused batches: late, a joint index past the wearer, an anchor not
 *     configured, too many; each counted and answered with an error, the
 *     stream goes on
 *   - re-announcing: the same session changes only the anchors, a new
 *     session resets; a UDP Announce cannot take the name while the source
 *     is attached
 *   - an attached stream is never retired, however idle; after
 *     rd_stream_local_gone it is retired by the usual rule, and a source
 *     that comes back before that gets the same stream
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "rd_daemon.h"
#include "rd_in_udp.h"
#include "rd_udp.h"
#include "rd_settings.h"
#include "rdt.h"
#include "rt_math.h"

#define CMU_M (0.0254 / 0.45)

static rd_daemon D;
static rdt_sub U;

/* The daemon's loop, by hand: read what came, solve, and let the
 * subscriber read what went. */
static void drive(int rounds)
{
	for (int i = 0; i < rounds; i++) {
		rd_in_udp_drain(&D);
		rd_streams_solve_pending(&D);
		rdt_sub_pump(&U, 1);
	}
}

static double as_float(double v)
{
	volatile float f = (float)v; /* see rdt_tool.c as_float */
	return f;
}

int main(int argc, char **argv)
{
	if (argc < 2) {
		fprintf(stderr, "usage: %s DATA_DIR\n", argv[0]);
		return 2;
	}
	char bvh[1024], dir[] = "/tmp/rdlocal.XXXXXX", conf[64], ctl[64], listen[32];
	snprintf(bvh, sizeof bvh, "%s/cmu-mb_13_29-short.bvh", argv[1]);
	if (!mkdtemp(dir))
		return 1;
	snprintf(conf, sizeof conf, "%s/empty.conf", dir);
	snprintf(ctl, sizeof ctl, "%s/control", dir);
	FILE *cf = fopen(conf, "w");
	if (cf)
		fclose(cf);
	snprintf(listen, sizeof listen, "127.0.0.1:%d", rdt_free_port());
	rd_cli cli;
	rd_cli_init(&cli);
	cli.config = conf;
	cli.set[RD_S_CONTROL] = ctl;
	cli.set[RD_S_LISTEN] = listen;
	cli.set[RD_S_BUDGET_MS] = "1000"; /* what is computed, not how fast */
	/* a pair missing from a frame keeps its value for hold_ms of receive
	 * time: the local stream's frame is taken in before the UDP one's
	 * datagrams are read, so a stall of this process between the two
	 * (a loaded machine) expired a pair in one stream only (local vs UDP
	 * 0.0197 m apart). Held 10 s, the longest allowed: what is compared is
	 * the two paths, not the hold (the core's tests have that) */
	cli.set[RD_S_HOLD_MS] = "10000";
	cli.set[RD_S_LOG_LEVEL] = "notice";
	rd_log_init(RD_LOG_NOTICE);
	rt_err err;
	if (rd_daemon_init(&D, &cli, &err)) {
		fprintf(stderr, "rd_daemon_init: %s\n", err.msg);
		return 1;
	}
	const int port = atoi(strrchr(listen, ':') + 1);
	const char *const names[] = {"dev", "udp"};
	rdt_sub_open(&U, port, names, 2, 0);
	drive(20);
	RDT_CHECK(U.verified, "the subscriber is verified");

	/* the wearer as the wire carries it: float offsets, End Sites only
	 * where not zero (what retarget-send and rdt_sender announce) */
	static rdt_sender snd;
	if (rdt_sender_open(&snd, bvh, "udp", port))
		return 1;
	static rt_skeleton w;
	w = snd.bvh.skel;
	for (int j = 0; j < w.njoints; j++) {
		rt_joint *J = &w.joints[j];
		for (int i = 0; i < 3; i++) {
			J->offset[i] = as_float(J->offset[i]);
			J->end_offset[i] = as_float(J->end_offset[i]);
		}
		if (rt_v3norm(J->end_offset) == 0)
			J->has_end = 0;
	}
	static rt_suit suit;
	if (rt_suit_layout(&suit, &w, "default", &err) ||
	    rt_suit_anchors(&suit, "default", 1 / CMU_M, &err)) {
		fprintf(stderr, "%s\n", err.msg);
		return 1;
	}
	double anc[RT_MAX_ANCHORS][3];
	for (int k = 0; k < suit.nanchors; k++)
		for (int i = 0; i < 3; i++)
			anc[k][i] = as_float(suit.anchor[k][i]);

	/* ------------------------------------------- local and UDP alike */
	rd_stream *s = rd_stream_local(&D, "dev", 77, &w, RETARGETD__V1__UNITS__UNITS_CMU, 0,
				       suit.nanchors, (const double(*)[3])anc, &err);
	RDT_CHECK(s && s->rigged && s->local && s->attached, "rd_stream_local: %s",
		  s ? s->rig_error : err.msg);
	if (!s)
		return 1;
	/* the UDP stream has the take's frame time from its announcement, a
	 * device the rate it is set to ([device] rate_hz): the same here */
	if (s)
		s->rate_frame_time = (float)snd.bvh.frame_time;
	rdt_sender_suit_anchors(&snd, &suit);
	drive(10);
	rd_stream *su = rd_stream_find(&D, "udp");
	RDT_CHECK(su && su->rigged, "the UDP stream is there");
	RDT_CHECK(s->src_hash == snd.hash, "local skeleton hash %08x, announced %08x", s->src_hash,
		  snd.hash);
	RDT_CHECK(s->nanchors == 4 && su && su->nanchors == 4, "anchors");
	rdt_sstream *pl = rdt_sub_stream(&U, "dev"), *pu = rdt_sub_stream(&U, "udp");
	RDT_CHECK(pl && pl->target.have && pu && pu->target.have, "target skeletons");

	static rt_dist_meas m[RT_SUIT_MAX_MEAS];
	static double pos[RT_MAX_JOINTS][3];
	rt_suit_rng gl, gu;
	rt_suit_rng_seed(&gl, 9);
	rt_suit_rng_seed(&gu, 9);
	const double sigma = 0.005 / CMU_M;
	const int nf = snd.bvh.nframes;
	for (int f = 0; f < nf; f++) {
		const rt_skeleton *k = &snd.bvh.skel;
		rt_skel_fk(k, snd.bvh.motion + (size_t)f * (size_t)k->nchannels, pos, NULL, NULL);
		int n = rt_suit_measure(&suit, (const double(*)[3])pos, sigma, 0.1, &gl, m,
					RT_SUIT_MAX_MEAS);
		for (int i = 0; i < n; i++) /* as the wire would carry them */
			m[i].d = as_float(m[i].d);
		/* in two batches, the frame ending with the second */
		int h = n / 3, rc;
		rc = rd_stream_local_distances(&D, s, (uint64_t)f, f, rt_now_ns(), m, h, 0, &err);
		rc |= rd_stream_local_distances(&D, s, (uint64_t)f, f, rt_now_ns(), m + h, n - h, 1,
						&err);
		RDT_CHECK(rc == 0, "frame %d: %s", f, err.msg);
		rdt_sender_suit(&snd, &suit, f, sigma, 0.1, &gu, (uint64_t)f, NULL, NULL);
		drive(3);
	}
	drive(20);
	RDT_CHECK(s->frames_in == (uint64_t)nf && s->frames_out == (uint64_t)nf &&
		      s->dist_parts == 2 * (uint64_t)nf && s->input == RD_INPUT_DISTANCES,
		  "local: in %llu out %llu parts %llu", (unsigned long long)s->frames_in,
		  (unsigned long long)s->frames_out, (unsigned long long)s->dist_parts);
	RDT_CHECK(su && su->frames_out == (uint64_t)nf, "udp: out %llu",
		  su ? (unsigned long long)su->frames_out : 0);
	RDT_CHECK(pl && pl->poses == nf && pu && pu->poses == nf, "poses received: %ld, %ld",
		  pl ? pl->poses : 0, pu ? pu->poses : 0);
	if (pl && pu) {
		double worst = 0;
		for (int f = 0; f < nf; f++)
			for (int j = 0; pl->got[f] && pu->got[f] && j < pl->njoints; j++)
				for (int i = 0; i < 3; i++)
					worst =
					    fmax(worst, fabs(pl->pos[f][j][i] - pu->pos[f][j][i]));
		rdt_note("local vs UDP: max joint coordinate difference %.3g mm",
			 1e3 * worst * CMU_M);
		RDT_CHECK(worst * CMU_M <= 1e-4, "local and UDP poses differ by %.3g m",
			  worst * CMU_M);
	}

	/* --------------------------------------------------------- refused */
	uint64_t q = (uint64_t)nf;
	rt_dist_meas bad[2] = {{.a = 0, .b = 5, .d = 10, .conf = 1},
			       {.a = 1, .b = 6, .d = 10, .conf = 1}};
	RDT_CHECK(rd_stream_local_distances(&D, s, q - 1, 0, rt_now_ns(), bad, 2, 1, &err) ==
			  RT_ERR_INVALID &&
		      s->drops[RD_DROP_LATE] == 1,
		  "a frame already solved is late: %s", err.msg);
	bad[1].b = w.njoints;
	RDT_CHECK(rd_stream_local_distances(&D, s, q, 0, rt_now_ns(), bad, 2, 1, &err) ==
			  RT_ERR_INVALID &&
		      s->drops[RD_DROP_DIST_REFUSED] == 1,
		  "a joint past the wearer: %s", err.msg);
	bad[1].b = RT_ANCHOR_NODE(4);
	RDT_CHECK(rd_stream_local_distances(&D, s, q, 0, rt_now_ns(), bad, 2, 1, &err) ==
			  RT_ERR_INVALID &&
		      s->drops[RD_DROP_DIST_REFUSED] == 2 && strstr(err.msg, "anchor"),
		  "an anchor not configured: %s", err.msg);
	RDT_CHECK(rd_stream_local_distances(&D, s, q, 0, rt_now_ns(), m, RTW_MAX_DIST_PAIRS + 1, 1,
					    &err) == RT_ERR_LIMIT,
		  "too many: %s", err.msg);
	bad[1].b = 6;
	RDT_CHECK(rd_stream_local_distances(&D, s, q, 0, rt_now_ns(), bad, 2, 1, &err) == 0,
		  "the stream goes on: %s", err.msg);
	drive(5);
	RDT_CHECK(s->frames_out == (uint64_t)nf + 1, "the frame after the refusals solved");

	/* ---------------------------------------------------- re-announcing */
	uint64_t rebuilds = s->rebuilds, sessions = s->sessions;
	rd_stream *s2 = rd_stream_local(&D, "dev", 77, &w, RETARGETD__V1__UNITS__UNITS_CMU, 0, 3,
					(const double(*)[3])anc, &err);
	RDT_CHECK(s2 == s && s->nanchors == 3 && s->rebuilds == rebuilds &&
		      s->sessions == sessions && s->have_seq,
		  "the same session again: a repeat, the anchors changed");
	RDT_CHECK(rd_stream_local(&D, "dev", 78, &w, RETARGETD__V1__UNITS__UNITS_CMU, 0, 3,
				  (const double(*)[3])anc, &err) == s &&
		      s->sessions == sessions + 1 && !s->have_seq && s->rebuilds == rebuilds,
		  "a new session resets the stream, the rig stays");
	RDT_CHECK(rd_stream_local_distances(&D, s, 0, 0, rt_now_ns(), bad, 2, 1, &err) == 0,
		  "sequence 0 of the new session: %s", err.msg);
	long long bad_ann = (long long)rd_in_udp_socket(&D)->bad[RD_BAD_ANNOUNCE];
	char keep[RTW_MAX_NAME + 1];
	memcpy(keep, snd.stream, sizeof keep);
	snprintf(snd.stream, sizeof snd.stream, "dev");
	rdt_sender_announce(&snd);
	drive(5);
	memcpy(snd.stream, keep, sizeof keep);
	RDT_CHECK((long long)rd_in_udp_socket(&D)->bad[RD_BAD_ANNOUNCE] > bad_ann && s->local && s->session == 78,
		  "a UDP Announce cannot take an attached local stream's name");
	rt_skeleton *bogus = malloc(sizeof *bogus);
	*bogus = w;
	bogus->joints[3].parent = 7;
	RDT_CHECK(!rd_stream_local(&D, "dev2", 1, bogus, 4, 0, 0, NULL, &err) &&
		      !rd_stream_local(&D, "dev2", 1, &w, 9, 0, 0, NULL, &err) &&
		      !rd_stream_local(&D, "", 1, &w, 4, 0, 0, NULL, &err) &&
		      !rd_stream_local(&D, "dev2", 1, &w, 4, 0, RT_MAX_ANCHORS + 1,
				       (const double(*)[3])anc, &err),
		  "bad arguments refused");
	free(bogus);

	char *st = rd_status_text(&D, 1);
	RDT_CHECK(st && strstr(st, "stream.dev.input distances\n") &&
		      strstr(st, "stream.dev.local 1\n") && strstr(st, "stream.dev.attached 1\n") &&
		      strstr(st, "stream.dev.anchors 3\n"),
		  "counters");
	free(st);
	st = rd_status_text(&D, 0);
	RDT_CHECK(st && strstr(st, "from a local device") &&
		      strstr(st, "input distances, 3 anchors"),
		  "status");
	free(st);

	/* ------------------------------------------------------ retirement */
	const int64_t to = (int64_t)D.cfg.stream_timeout_ms * 1000000;
	rd_streams_tick(&D, rt_now_ns() + 100 * to);
	RDT_CHECK(rd_stream_find(&D, "dev") == s, "an attached, idle local stream is not retired");
	rd_stream_local_gone(&D, s);
	RDT_CHECK(!s->attached && s->sources_gone == 1, "gone: counted");
	RDT_CHECK(rd_stream_local_distances(&D, s, 1, 0, rt_now_ns(), bad, 2, 1, &err) ==
		      RT_ERR_INVALID,
		  "no distances once gone");
	rd_streams_tick(&D, rt_now_ns() + to / 2);
	RDT_CHECK(rd_stream_find(&D, "dev") == s, "kept for its subscribers for a while");
	RDT_CHECK(rd_stream_local(&D, "dev", 78, &w, RETARGETD__V1__UNITS__UNITS_CMU, 0, 3,
				  (const double(*)[3])anc, &err) == s &&
		      s->attached,
		  "a source that comes back gets its stream");
	rd_stream_local_gone(&D, s);
	uint64_t retired = D.streams_retired;
	rd_streams_tick(&D, rt_now_ns() + to + 1000000000LL);
	RDT_CHECK(!rd_stream_find(&D, "dev") && D.streams_retired == retired + 1,
		  "retired by the usual rule once gone");

	rdt_sender_close(&snd);
	rdt_sub_close(&U, 1);
	rd_daemon_free(&D);
	unlink(ctl);
	unlink(conf);
	rmdir(dir);
	if (rdt_failures)
		fprintf(stderr, "%d failures\n", rdt_failures);
	return rdt_failures ? 1 : 0;
}
