/* Fault tests over loopback, the tests' own protocol implementation: in
 * each scenario a clean stream B and a clean subscriber must keep being
 * served while something goes wrong elsewhere, and the daemon's counters
 * must say what happened.
 *
 *   lossy       stream A: 10% of datagrams dropped, 10% duplicated, 10%
 *               reordered (held back behind the next one)
 *   restart     A's sender restarts mid-take (new session, sequence 0),
 *               and a stray datagram of the old session arrives after
 *   vanish      a second subscriber disappears without unsubscribing
 *   flood       garbage from another socket: random bytes, oversized,
 *               wrong version, NaN, wrong joint counts, unannounced
 *               streams, short Subscribes
 *   nocookie    a subscriber that never echoes its cookie gets one Cookie
 *               per Subscribe and nothing else
 *   cap         past max_subscribers: Error TOO_MANY_SUBSCRIBERS
 *   reload      SIGHUP with one profile changed: only that stream is
 *               rebuilt and its subscriber gets the new target skeleton;
 *               then with the solver changed: every stream is rebuilt
 *   retire      a silent stream is retired; its next frame is answered
 *               with an AnnounceRequest and it comes back
 *   daemon      the daemon restarts mid-stream: the sender re-announces
 *               on request and the stream recovers
 */
#include <math.h>
#include <signal.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <unistd.h>

#include "rdt.h"

static const char *exe, *data;
static char bvh[1024];

typedef struct scene {
	rdt_daemon d;
	rdt_sender a, b;
	rdt_sub u;
	int fa, fb;	    /* next frame index of A, B */
	uint64_t qa, qb;    /* next sequence */
	int b_sent;
} scene;

static long long C(scene *s, const char *key) { return rdt_counter(&s->d, key); }

static int scene_start(scene *s, const char *const *args)
{
	memset(s, 0, sizeof *s);
	if (rdt_daemon_start(&s->d, exe, args))
		return -1;
	rdt_sub_open(&s->u, s->d.port, NULL, 0, 0);
	rdt_sub_pump(&s->u, 100);
	if (rdt_sender_open(&s->a, bvh, "A", s->d.port) || rdt_sender_open(&s->b, bvh, "B", s->d.port))
		return -1;
	rdt_sender_announce(&s->a);
	rdt_sender_announce(&s->b);
	rdt_sub_pump(&s->u, 100);
	return 0;
}

static void scene_stop(scene *s, const char *what)
{
	rdt_sender_close(&s->a);
	rdt_sender_close(&s->b);
	rdt_sub_close(&s->u, 1);
	int rc = rdt_daemon_stop(&s->d);
	RDT_CHECK(rc == 0, "%s: retargetd exit status %d", what, rc);
}

/* One tick (~4 ms, 250 Hz): B's next frame (clean), then pump. A is left
 * to the scenario. */
static void tick_b(scene *s, int ms)
{
	rdt_sender_frame(&s->b, s->fb, s->qb++, rdt_now_ns(), NULL, NULL);
	s->fb = (s->fb + 1) % s->b.bvh.nframes;
	s->b_sent++;
	rdt_sender_poll(&s->b);
	rdt_sub_pump(&s->u, ms);
}

/* B must have been served: every frame taken in, every frame published
 * that was not replaced by a newer one before it could be solved (overrun:
 * only when the machine stalls the daemon for more than a frame period,
 * which a loaded machine decides, so counted, not capped: 34 of 241 and
 * 107 of 712 were measured at load average 12), nothing dropped for any
 * other reason, and every pose published received by the clean
 * subscriber. */
static void check_b(scene *s, const char *what)
{
	/* until the daemon has read, solved and sent all of B, and the
	 * subscriber has read it: a loaded machine may take seconds (a fixed
	 * 200 ms read 298 of 300 frames in once); 60 s at most */
	long long in, out, ov;
	long got;
	const int64_t end = rdt_now_ns() + 60 * (int64_t)1000000000;
	do {
		rdt_sub_pump(&s->u, 50);
		in = C(s, "stream.B.frames_in"), out = C(s, "stream.B.frames_out"),
		ov = C(s, "stream.B.drop.overrun");
		rdt_sstream *st = rdt_sub_stream(&s->u, "B");
		got = st ? st->poses : 0;
	} while (!(in == s->b_sent && out + ov == in && got == out) && rdt_now_ns() < end);
	rdt_note("%s: clean stream B: %d sent, %lld in, %lld out, %lld overrun, %ld received", what,
		 s->b_sent, in, out, ov, got);
	RDT_CHECK(in == s->b_sent && out + ov == in && out > 0,
		  "%s: B in %lld out %lld overrun %lld of %d", what, in, out, ov, s->b_sent);
	RDT_CHECK(got == out, "%s: the clean subscriber got %ld of B's %lld poses", what, got, out);
	static const char *const r[] = {"late", "duplicate", "incomplete",
					"stale_session", "joints", "not_announced", "no_rig"};
	for (size_t i = 0; i < sizeof r / sizeof r[0]; i++) {
		char k[64];
		snprintf(k, sizeof k, "stream.B.drop.%s", r[i]);
		long long v = C(s, k);
		RDT_CHECK(v == 0, "%s: B dropped %lld as %s", what, v, r[i]);
	}
}

/* ------------------------------------------------------------- lossy */

static void lossy(void)
{
	scene s;
	if (scene_start(&s, NULL)) {
		RDT_CHECK(0, "lossy: start");
		return;
	}
	rdt_faulty f = {.s = &s.a, .seed = 42};
	int n = s.a.bvh.nframes;
	for (int i = 0; i < n; i++) {
		rdt_sender_frame(&s.a, i, (uint64_t)i, rdt_now_ns(), rdt_emit_faulty, &f);
		tick_b(&s, 4);
	}
	rdt_sub_pump(&s.u, 200);
	long long late = C(&s, "stream.A.drop.late"), dup = C(&s, "stream.A.drop.duplicate"),
		  lost = C(&s, "stream.A.lost"), in = C(&s, "stream.A.frames_in"),
		  out = C(&s, "stream.A.frames_out");
	rdt_sstream *st = rdt_sub_stream(&s.u, "A");
	rdt_note("lossy: A: %d frames, %d dropped, %d duplicated, %d reordered on the way; daemon: "
		 "in %lld, out %lld, late %lld, duplicate %lld, lost %lld; subscriber got %ld",
		 n, f.dropped, f.duplicated, f.reordered, in, out, late, dup, lost,
		 st ? st->poses : 0);
	RDT_CHECK(dup >= f.duplicated, "lossy: %lld duplicates counted, %d sent", dup, f.duplicated);
	RDT_CHECK(late > 0 && late <= f.reordered, "lossy: late %lld, %d reordered", late,
		  f.reordered);
	RDT_CHECK(lost > 0, "lossy: no loss counted");
	/* a frame accepted while the previous one waits is replaced (overrun,
	 * as for the clean stream: a slow or sanitized build falls behind;
	 * counted, not capped) */
	long long aov = C(&s, "stream.A.drop.overrun");
	RDT_CHECK(in == out + aov && out > 0 && st && st->poses == out,
		  "lossy: A in %lld out %lld overrun %lld got %ld", in, out, aov, st ? st->poses : 0);
	RDT_CHECK(in + late >= n - f.dropped && in <= n - f.dropped,
		  "lossy: %lld accepted + %lld late vs %d arrived", in, late, n - f.dropped);
	/* what came through still matches offline over the frames it saw */
	if (st) {
		int sel[RDT_MAX_FRAMES], ns = 0;
		for (int q = 0; q < n; q++)
			if (st->got[q])
				sel[ns++] = q;
		rdt_offline off;
		static const char *const none[] = {NULL};
		if (!rdt_offline_run_frames(&off, bvh, none, sel, ns)) {
			double w = 0;
			for (int i = 0; i < ns; i++)
				w = fmax(w, rdt_offline_err(&off, i, (const float(*)[3])st->pos[sel[i]],
							    st->njoints));
			rdt_note("lossy: A's %d poses vs offline: max %.4f%% of body height", ns,
				 100 * w);
			RDT_CHECK(w <= 0.01, "lossy: A off by %.4f of the body height", w);
			rdt_offline_free(&off);
		}
	}
	check_b(&s, "lossy");
	scene_stop(&s, "lossy");
}

/* ----------------------------------------------------------- restart */

static void restart(void)
{
	scene s;
	if (scene_start(&s, NULL)) {
		RDT_CHECK(0, "restart: start");
		return;
	}
	uint64_t old = s.a.session;
	for (int i = 0; i < 120; i++) {
		rdt_sender_frame(&s.a, i, (uint64_t)i, rdt_now_ns(), NULL, NULL);
		tick_b(&s, 4);
	}
	/* a new process: new session, sequence from 0, announce first */
	s.a.session = old ^ 0xdeadbeef12345678ull;
	rdt_sender_announce(&s.a);
	for (int i = 120; i < 241; i++) {
		rdt_sender_frame(&s.a, i, (uint64_t)(i - 120), rdt_now_ns(), NULL, NULL);
		if (i == 130) {
			/* a stray datagram of the old session */
			uint64_t cur = s.a.session;
			s.a.session = old;
			rdt_sender_frame(&s.a, i, 500, rdt_now_ns(), NULL, NULL);
			s.a.session = cur;
		}
		tick_b(&s, 4);
	}
	/* until the daemon has solved (or replaced) A's 241 frames and the
	 * subscriber has read what it published: 60 s at most */
	rdt_sstream *st;
	long long out, aov;
	const int64_t end = rdt_now_ns() + 60 * (int64_t)1000000000;
	do {
		rdt_sub_pump(&s.u, 50);
		st = rdt_sub_stream(&s.u, "A");
		out = C(&s, "stream.A.frames_out"), aov = C(&s, "stream.A.drop.overrun");
	} while (!(out + aov == 241 && st && st->sessions_seen == 2 && st->poses == out) &&
		 rdt_now_ns() < end);
	long long sess = C(&s, "stream.A.sessions"), stale = C(&s, "stream.A.drop.stale_session");
	rdt_note("restart: A: sessions %lld, stale %lld, out %lld; subscriber saw %llu sessions, "
		 "%ld poses",
		 sess, stale, out, st ? (unsigned long long)st->sessions_seen : 0, st ? st->poses : 0);
	RDT_CHECK(sess == 1, "restart: %lld new sessions", sess);
	RDT_CHECK(stale == 1, "restart: %lld stale-session drops", stale);
	/* overruns: a loaded machine's, counted, not capped */
	RDT_CHECK(out + aov == 241 && out > 0, "restart: A out %lld overrun %lld", out, aov);
	RDT_CHECK(st && st->sessions_seen == 2 && st->poses == out, "restart: subscriber view");
	/* after the restart the stream restarted cold and matches offline
	 * over the frames of 120.. it solved (a take of its own; the offline
	 * run solves the same frames, so overruns change both alike) */
	if (st) {
		int sel[121], ns = 0;
		for (int q = 0; q < 121; q++)
			if (st->got[q])
				sel[ns++] = 120 + q;
		rdt_offline off;
		static const char *const none[] = {NULL};
		if (ns > 0 && !rdt_offline_run_frames(&off, bvh, none, sel, ns)) {
			double w = 0;
			for (int k = 0; k < ns; k++)
				w = fmax(w, rdt_offline_err(&off, k,
							    (const float(*)[3])st->pos[sel[k] - 120],
							    st->njoints));
			rdt_note("restart: second session vs offline from frame 120: max %.4f%%",
				 100 * w);
			RDT_CHECK(w <= 0.01, "restart: off by %.4f", w);
			rdt_offline_free(&off);
		}
	}
	check_b(&s, "restart");
	scene_stop(&s, "restart");
}

/* ------------------------------------------------------------ vanish */

static void vanish(void)
{
	scene s;
	if (scene_start(&s, NULL)) {
		RDT_CHECK(0, "vanish: start");
		return;
	}
	rdt_sub v;
	rdt_sub_open(&v, s.d.port, NULL, 0, 0);
	int n = 0;
	int64_t t0 = rdt_now_ns();
	while (rdt_now_ns() - t0 < 4500000000LL) {
		tick_b(&s, 2);
		if (v.fd >= 0) {
			rdt_sub_pump(&v, 2);
			if (++n == 100) {
				RDT_CHECK(C(&s, "subscribers") == 2, "vanish: 2 subscribers");
				/* gone: no Unsubscribe, no more heartbeats */
				rdt_sub_close(&v, 0);
			}
		}
	}
	long long exp = C(&s, "subscribers_expired"), subs = C(&s, "subscribers");
	rdt_note("vanish: expired %lld, subscribers now %lld", exp, subs);
	RDT_CHECK(exp == 1 && subs == 1, "vanish: expired %lld, %lld left", exp, subs);
	check_b(&s, "vanish");
	scene_stop(&s, "vanish");
}

/* ------------------------------------------------------------- flood */

static void flood(void)
{
	/* a token bucket of 5000 datagrams a second, 1000 deep: the default
	 * (20000, 4000) took the 8000-datagram burst below within its refill
	 * when a loaded machine spread the burst over more than 0.2 s (kernel
	 * receive times); this one needs 1.4 s for that */
	char conf[128];
	snprintf(conf, sizeof conf, "/tmp/rdt-flood-%d.conf", (int)getpid());
	FILE *cf = fopen(conf, "w");
	fprintf(cf, "[daemon]\nsource_rate = 5000\nsource_burst = 1000\n");
	fclose(cf);
	const char *args[] = {"--config", conf, NULL};
	scene s;
	if (scene_start(&s, args)) {
		RDT_CHECK(0, "flood: start");
		return;
	}
	unlink(conf);
	rdt_sender g; /* the flooder: another socket, a copy of A's skeleton */
	rdt_sender_open(&g, bvh, "A", s.d.port);
	unsigned seed = 7;
	uint8_t junk[2000];
	long sent = 0;
	int64_t t0 = rdt_now_ns();
	for (int i = 0; i < 241; i++) {
		rdt_sender_frame(&s.a, i, (uint64_t)i, rdt_now_ns(), NULL, NULL);
		for (int k = 0; k < 60; k++, sent++) {
			unsigned r = rdt_rnd100(&seed);
			size_t len = 1 + rdt_rnd100(&seed) * 14;
			for (size_t b = 0; b < sizeof junk; b++)
				junk[b] = (uint8_t)rdt_rnd100(&seed);
			if (r < 40) { /* random bytes */
				rdt_sender_send_raw(&g, junk, len);
			} else if (r < 50) { /* oversized */
				rdt_sender_send_raw(&g, junk, 1500 + rdt_rnd100(&seed) * 5);
			} else if (r < 60) { /* a valid frame with another version */
				uint8_t buf[RTW_MAX_DATAGRAM];
				rtw_packet p;
				rtw_packet_init(&p);
				p.version = 2;
				Retargetd__V1__AnnounceRequest ar = RETARGETD__V1__ANNOUNCE_REQUEST__INIT;
				ar.stream = "A";
				p.body_case = RETARGETD__V1__PACKET__BODY_ANNOUNCE_REQUEST;
				p.announce_request = &ar;
				size_t n = rtw_encode(&p, buf, sizeof buf);
				rdt_sender_send_raw(&g, buf, n);
			} else if (r < 70) { /* NaN in a frame of A */
				float keep = g.pos[i][3][1];
				g.pos[i][3][1] = NAN;
				g.session = s.a.session;
				rdt_sender_frame(&g, i, 100000 + (uint64_t)k, 0, NULL, NULL);
				g.pos[i][3][1] = keep;
			} else if (r < 80) { /* A's session and hash, wrong joint count */
				g.session = s.a.session;
				int keep = g.nann;
				g.nann -= 2;
				rdt_sender_frame(&g, i, 200000 + (uint64_t)k, 0, NULL, NULL);
				g.nann = keep;
			} else if (r < 90) { /* a stream nobody announced */
				snprintf(g.stream, sizeof g.stream, "ghost%u", rdt_rnd100(&seed) % 4);
				rdt_sender_frame(&g, i, (uint64_t)k, 0, NULL, NULL);
				snprintf(g.stream, sizeof g.stream, "A");
			} else { /* a Subscribe far too short to earn a Cookie */
				static const uint8_t shortsub[] = {0x08, 0x01, 0x6a, 0x02, 0x20, 0x01};
				rdt_sender_send_raw(&g, shortsub, sizeof shortsub);
			}
		}
		if (i == 120) {
			/* and one burst, far over the source's token bucket */
			for (int k = 0; k < 8000; k++, sent++)
				rdt_sender_send_raw(&g, junk, 1 + (size_t)(k % 300));
		}
		tick_b(&s, 4);
	}
	double secs = (double)(rdt_now_ns() - t0) * 1e-9;
	rdt_sub_pump(&s.u, 200);
	/* whatever came back to the flooder: AnnounceRequests only */
	rtw_arena *ar = malloc(sizeof *ar);
	long back = 0, areq = 0;
	uint8_t buf[2048];
	for (;;) {
		ssize_t k = recv(g.fd, buf, sizeof buf, MSG_DONTWAIT);
		if (k < 0)
			break;
		back++;
		rtw_packet *p;
		if (rtw_decode(ar, buf, (size_t)k, &p) == RTW_OK &&
		    p->body_case == RETARGETD__V1__PACKET__BODY_ANNOUNCE_REQUEST)
			areq++;
	}
	free(ar);
	static const char *const keys[] = {"bad.size", "bad.malformed", "bad.version", "bad.nonfinite",
					   "bad.unannounced", "bad.rate_limited", "stream.A.drop.joints"};
	char line[512];
	size_t off = 0;
	for (size_t i = 0; i < sizeof keys / sizeof keys[0]; i++) {
		long long v = C(&s, keys[i]);
		off += (size_t)snprintf(line + off, sizeof line - off, " %s %lld", keys[i], v);
		RDT_CHECK(v > 0, "flood: %s not counted", keys[i]);
	}
	rdt_note("flood: %ld garbage datagrams;%s; %ld came back to the flooder (%ld AnnounceRequests)",
		 sent, line, back, areq);
	RDT_CHECK(back == areq, "flood: the flooder got %ld datagrams that are not AnnounceRequests",
		  back - areq);
	/* 4 ghost streams, at most one request each per 250 ms */
	long bound = 4 * (long)(secs / 0.25 + 2);
	RDT_CHECK(areq <= bound, "flood: %ld AnnounceRequests in %.2f s is not rate limited (%ld)",
		  areq, secs, bound);
	long long aout = C(&s, "stream.A.frames_out"), aov = C(&s, "stream.A.drop.overrun");
	RDT_CHECK(aout + aov == 241 && aov <= 24,
		  "flood: A (valid frames among the garbage) out %lld overrun %lld", aout, aov);
	check_b(&s, "flood");
	rdt_sender_close(&g);
	scene_stop(&s, "flood");
}

/* ---------------------------------------------------------- nocookie */

static void nocookie(void)
{
	scene s;
	if (scene_start(&s, NULL)) {
		RDT_CHECK(0, "nocookie: start");
		return;
	}
	rdt_sub q;
	rdt_sub_open(&q, s.d.port, NULL, 0, 0);
	q.echo = 0;
	int subs = 1;
	for (int i = 0; i < 241; i++) {
		rdt_sender_frame(&s.a, i, (uint64_t)i, rdt_now_ns(), NULL, NULL);
		tick_b(&s, 2);
		rdt_sub_pump(&q, 2);
		if (i % 50 == 49) {
			q.cookie = 0; /* it keeps what it got, but never echoes it */
			rdt_sub_subscribe(&q, 0);
			subs++;
		}
		if (i == 120) {
			/* a made-up cookie is no better than none */
			q.cookie = 0x1122334455667788ull;
			rdt_sub_subscribe(&q, 0);
			subs++;
			q.cookie = 0;
		}
	}
	rdt_sub_pump(&q, 200);
	rdt_note("nocookie: %d Subscribes sent (%zu bytes), got %ld datagrams: %ld Cookies (%zu bytes), "
		 "%ld errors, %d streams",
		 subs, q.last_request_len, q.datagrams, q.cookies, q.last_cookie_len, q.errors,
		 q.nstreams);
	RDT_CHECK(q.cookies == subs && q.datagrams == subs,
		  "nocookie: %ld datagrams, %ld cookies for %d Subscribes", q.datagrams, q.cookies,
		  subs);
	RDT_CHECK(q.last_cookie_len < q.last_request_len, "nocookie: cookie not smaller");
	RDT_CHECK(C(&s, "subscribers") == 1, "nocookie: it must not be a subscriber");
	RDT_CHECK(C(&s, "cookies_bad") == 1, "nocookie: the made-up cookie not counted");
	rdt_sub_close(&q, 0);
	check_b(&s, "nocookie");
	scene_stop(&s, "nocookie");
}

/* --------------------------------------------------------------- cap */

static void cap(void)
{
	/* (and the busy-poll loop, which must serve as the sleeping one) */
	static const char *const args[] = {"--max-subscribers", "2", "--busy-poll-us", "300", NULL};
	scene s;
	if (scene_start(&s, args)) {
		RDT_CHECK(0, "cap: start");
		return;
	}
	rdt_sub v, w;
	rdt_sub_open(&v, s.d.port, NULL, 0, 0);
	rdt_sub_pump(&v, 100);
	rdt_sub_open(&w, s.d.port, NULL, 0, 0);
	rdt_sub_pump(&w, 100);
	/* every pose of B published while it is subscribed: 50 frames less
	 * those a stalled daemon replaced by the next (overrun, counted) */
	const long long out0 = C(&s, "stream.B.frames_out");
	for (int i = 0; i < 50; i++) {
		tick_b(&s, 2);
		rdt_sub_pump(&v, 1);
		rdt_sub_pump(&w, 1);
	}
	rdt_sub_pump(&v, 200);
	const long long vout = C(&s, "stream.B.frames_out") - out0;
	rdt_sstream *vb = rdt_sub_stream(&v, "B");
	rdt_note("cap: second subscriber %ld of %lld poses; third: %ld errors (code %d), %ld poses",
		 vb ? vb->poses : 0, vout, w.errors, w.last_error, w.nstreams ? w.st[0]->poses : 0);
	RDT_CHECK(vb && vout > 0 && vb->poses == vout,
		  "cap: the second subscriber is served (%ld of the %lld poses published)",
		  vb ? vb->poses : 0, vout);
	RDT_CHECK(w.errors >= 1 && w.last_error == RETARGETD__V1__ERROR__CODE__TOO_MANY_SUBSCRIBERS,
		  "cap: no TOO_MANY_SUBSCRIBERS");
	RDT_CHECK(w.nstreams == 0, "cap: the refused subscriber got stream data");
	RDT_CHECK(C(&s, "subscribers_refused") >= 1, "cap: refusal not counted");
	rdt_sub_close(&v, 1);
	rdt_sub_close(&w, 0);
	check_b(&s, "cap");
	scene_stop(&s, "cap");
}

/* ------------------------------------------------------------ reload */

static void write_conf(const char *path, const char *b_scale, const char *solver)
{
	FILE *f = fopen(path, "w");
	fprintf(f, "[daemon]\nsubscriber_timeout_ms = 3000\nsolver = %s\n\n[profile long]\nscale = %s\n\n"
		   "[stream B]\nprofile = long\n", solver, b_scale);
	fclose(f);
}

static void reload(void)
{
	char conf[128];
	snprintf(conf, sizeof conf, "/tmp/rdt-reload-%d.conf", (int)getpid());
	write_conf(conf, "*ForeArm=1.2", "fast");
	const char *args[] = {"--config", conf, NULL};
	scene s;
	if (scene_start(&s, args)) {
		RDT_CHECK(0, "reload: start");
		return;
	}
	for (int i = 0; i < 120; i++) {
		rdt_sender_frame(&s.a, i, (uint64_t)i, rdt_now_ns(), NULL, NULL);
		tick_b(&s, 4);
	}
	rdt_sstream *sa = rdt_sub_stream(&s.u, "A"), *sb = rdt_sub_stream(&s.u, "B");
	int lh = rt_skel_find(&s.b.bvh.skel, "LeftHand");
	float before = sb ? hypotf(hypotf(sb->target.offsets[lh][0], sb->target.offsets[lh][1]),
				   sb->target.offsets[lh][2])
			  : 0;
	int ta = sa ? sa->targets : 0, tb = sb ? sb->targets : 0;
	write_conf(conf, "*ForeArm=1.5", "fast");
	rdt_daemon_signal(&s.d, SIGHUP);
	for (int i = 120; i < 241; i++) {
		rdt_sender_frame(&s.a, i, (uint64_t)i, rdt_now_ns(), NULL, NULL);
		tick_b(&s, 4);
	}
	rdt_sub_pump(&s.u, 200);
	float after = sb ? hypotf(hypotf(sb->target.offsets[lh][0], sb->target.offsets[lh][1]),
				  sb->target.offsets[lh][2])
			 : 0;
	long long ra = C(&s, "stream.A.rebuilds"), rb = C(&s, "stream.B.rebuilds");
	rdt_note("reload: rebuilds A %lld B %lld; target skeletons received A %d->%d, B %d->%d; B's "
		 "LeftHand bone %.4f -> %.4f",
		 ra, rb, ta, sa ? sa->targets : 0, tb, sb ? sb->targets : 0, before, after);
	RDT_CHECK(C(&s, "reloads") == 1, "reload: not counted");
	RDT_CHECK(ra == 1 && rb == 2, "reload: rebuilds A %lld (1) B %lld (2)", ra, rb);
	RDT_CHECK(sa && sa->targets == ta, "reload: A's subscriber got a new target");
	RDT_CHECK(sb && sb->targets == tb + 1, "reload: B's subscriber did not get the new target");
	RDT_CHECK(fabsf(after / before - 1.5f / 1.2f) < 1e-3, "reload: B's forearm %.4f -> %.4f", before,
		  after);
	RDT_CHECK(C(&s, "stream.A.frames_out") + C(&s, "stream.A.drop.overrun") == 241 &&
			  C(&s, "stream.A.drop.not_announced") == 0,
		  "reload: A interrupted");
	RDT_CHECK(C(&s, "stream.A.sessions") == 0, "reload: A reset");
	check_b(&s, "reload");

	/* a reload that changes only the solver: every stream gets a new
	 * retargeter (a cold start), its subscribers keep their target */
	write_conf(conf, "*ForeArm=1.5", "paper");
	rdt_daemon_signal(&s.d, SIGHUP);
	rdt_sub_pump(&s.u, 300);
	char *st = rdt_control(&s.d, "status");
	long long ra2 = C(&s, "stream.A.rebuilds"), rb2 = C(&s, "stream.B.rebuilds");
	rdt_note("reload: solver = paper: rebuilds A %lld B %lld", ra2, rb2);
	RDT_CHECK(C(&s, "reloads") == 2 && ra2 == ra + 1 && rb2 == rb + 1,
		  "reload: solver = paper: rebuilds A %lld B %lld (reloads %lld)", ra2, rb2,
		  C(&s, "reloads"));
	RDT_CHECK(st && strstr(st, "solver paper"), "reload: status does not say solver paper");
	free(st);
	scene_stop(&s, "reload");
	unlink(conf);
}

/* ------------------------------------------------------------ retire */

static void retire(void)
{
	char conf[128];
	snprintf(conf, sizeof conf, "/tmp/rdt-retire-%d.conf", (int)getpid());
	FILE *f = fopen(conf, "w");
	/* 2 s: B, which goes on, must not look silent that long; with 400 ms
	 * a sanitized build on a loaded machine stalled B past it (B retired
	 * too) */
	fprintf(f, "[daemon]\nstream_timeout_ms = 2000\n");
	fclose(f);
	const char *args[] = {"--config", conf, NULL};
	scene s;
	if (scene_start(&s, args)) {
		RDT_CHECK(0, "retire: start");
		return;
	}
	for (int i = 0; i < 50; i++) {
		rdt_sender_frame(&s.a, i, (uint64_t)i, rdt_now_ns(), NULL, NULL);
		tick_b(&s, 4);
	}
	/* A goes silent for 2.5 s (of the clock, not of ticks: a loaded
	 * machine stretches and shrinks them) while B goes on, and until the
	 * daemon has looked (it retires on its loop's wakeups: a stalled one
	 * later), 60 s at most */
	const int64_t t_silent = rdt_now_ns();
	long long retired, astill;
	do {
		tick_b(&s, 4);
		retired = C(&s, "streams_retired"), astill = C(&s, "stream.A.frames_in");
	} while (rdt_now_ns() - t_silent < 2500000000 ||
		 (retired == 0 && rdt_now_ns() - t_silent < 60 * (int64_t)1000000000));
	/* A comes back without announcing: it must be asked to */
	int asked = 0;
	for (int i = 50; i < 150; i++) {
		rdt_sender_frame(&s.a, i, (uint64_t)i, rdt_now_ns(), NULL, NULL);
		asked += rdt_sender_poll(&s.a);
		tick_b(&s, 4);
	}
	/* until what A's new stream took in is solved or replaced (60 s at
	 * most) */
	long long aout, ain, aov;
	const int64_t end = rdt_now_ns() + 60 * (int64_t)1000000000;
	do {
		rdt_sub_pump(&s.u, 50);
		ain = C(&s, "stream.A.frames_in"), aout = C(&s, "stream.A.frames_out"),
		aov = C(&s, "stream.A.drop.overrun");
	} while (aout + aov != ain && rdt_now_ns() < end);
	rdt_note("retire: retired %lld (A present after: %s); A asked to announce %d times, then %lld "
		 "frames in, %lld out, %lld overrun",
		 retired, astill < 0 ? "no" : "yes", asked, ain, aout, aov);
	RDT_CHECK(retired == 1 && astill < 0, "retire: A not retired");
	RDT_CHECK(asked >= 1 && asked <= 3, "retire: AnnounceRequests %d", asked);
	/* of 100 frames: the few before the re-announcement are not taken in
	 * (at most half: asked once or twice, answered at once), and the rest
	 * solved or replaced by the next (overrun: a loaded machine, counted) */
	RDT_CHECK(ain >= 50 && ain <= 100 && aout > 0 && aout + aov == ain,
		  "retire: A did not come back (%lld in, %lld out, %lld overrun)", ain, aout, aov);
	check_b(&s, "retire");
	scene_stop(&s, "retire");
	unlink(conf);
}

/* ------------------------------------------------------ daemon restart */

static void daemon_restart(void)
{
	scene s;
	if (scene_start(&s, NULL)) {
		RDT_CHECK(0, "daemon: start");
		return;
	}
	for (int i = 0; i < 50; i++) {
		rdt_sender_frame(&s.a, i, (uint64_t)i, rdt_now_ns(), NULL, NULL);
		tick_b(&s, 4);
	}
	int port = s.d.port;
	RDT_CHECK(rdt_daemon_stop(&s.d) == 0, "daemon: stop");
	/* a new daemon on the same port */
	rdt_daemon d2;
	int ok = 0;
	for (int tries = 0; tries < 5 && !ok; tries++) {
		memset(&d2, 0, sizeof d2);
		char listen[32];
		snprintf(listen, sizeof listen, "127.0.0.1:%d", port);
		const char *args[] = {"--listen", listen, NULL};
		ok = !rdt_daemon_start(&d2, exe, args);
	}
	RDT_CHECK(ok, "daemon: restart");
	if (!ok)
		return;
	s.d = d2;
	int asked = 0;
	for (int i = 50; i < 200; i++) {
		rdt_sender_frame(&s.a, i, (uint64_t)i, rdt_now_ns(), NULL, NULL);
		asked += rdt_sender_poll(&s.a);
		rdt_sender_poll(&s.b);
		rdt_sub_pump(&s.u, 4);
	}
	rdt_sub_pump(&s.u, 200);
	long long aout = C(&s, "stream.A.frames_out"), subs = C(&s, "subscribers");
	rdt_note("daemon: after a restart A was asked to announce %d times, %lld frames out, %lld "
		 "subscribers (re-verified)",
		 asked, aout, subs);
	/* of 150 frames after the restart (same slack as above) */
	RDT_CHECK(asked >= 1 && aout >= 120, "daemon: A did not recover (%d, %lld)", asked, aout);
	RDT_CHECK(subs == 1, "daemon: the subscriber did not re-subscribe");
	rdt_sender_close(&s.a);
	rdt_sender_close(&s.b);
	rdt_sub_close(&s.u, 1);
	RDT_CHECK(rdt_daemon_stop(&s.d) == 0, "daemon: stop");
}

int main(int argc, char **argv)
{
	if (argc < 3) {
		fprintf(stderr, "usage: %s RETARGETD DATA_DIR [SCENARIO...]\n", argv[0]);
		return 2;
	}
	exe = argv[1];
	data = argv[2];
	snprintf(bvh, sizeof bvh, "%s/cmu-mb_13_29-short.bvh", data);
	static const struct {
		const char *name;
		void (*fn)(void);
	} sc[] = {
		{"lossy", lossy}, {"restart", restart}, {"vanish", vanish},	{"flood", flood},
		{"nocookie", nocookie}, {"cap", cap},	{"reload", reload},	{"retire", retire},
		{"daemon", daemon_restart},
	};
	int only = argc > 4; /* argv[3] is retargetctl (unused here) */
	for (size_t i = 0; i < sizeof sc / sizeof sc[0]; i++) {
		int run = !only;
		for (int k = 4; k < argc; k++)
			run |= !strcmp(argv[k], sc[i].name);
		if (!run)
			continue;
		int before = rdt_failures;
		sc[i].fn();
		fprintf(stderr, "%s %s\n", rdt_failures == before ? "ok  " : "FAIL", sc[i].name);
	}
	return rdt_failures ? 1 : 0;
}
