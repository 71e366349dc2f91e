/* Unit tests for libretarget-client (clients/rtc.c) against a tiny fake
 * daemon in the test itself: a real UDP socket on 127.0.0.1 that decodes
 * what the library sends with the wire helpers and answers like
 * retargetd would.
 *
 *  - sender: a 128-joint skeleton with 63-byte names is announced (split),
 *    a 128-joint frame arrives split and reassembles exactly; an
 *    AnnounceRequest makes it announce again; periodic announcements.
 *  - distances: anchors go into every announcement part; a distance frame
 *    too big for a datagram arrives in numbered parts carrying every pair
 *    once, sequence numbers shared with position frames; bad pairs refused.
 *  - subscriber: the first Subscribe is padded and carries no cookie; the
 *    Cookie is echoed; heartbeats follow; a 128-joint target skeleton and
 *    pose arrive split, shuffled, with a duplicate and a late part, and
 *    come out whole; an unknown skeleton hash asks for the targets again;
 *    a new cookie (a restarted daemon) is echoed; an Error is reported;
 *    closing unsubscribes; a daemon that goes away and comes back on its
 *    port has the subscriber back within a few hundred milliseconds.
 */
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <setjmp.h>
#include <cmocka.h>

#include <arpa/inet.h>
#include <errno.h>
#include <math.h>
#include <netinet/in.h>
#include <poll.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <unistd.h>

#include "rt_wire.h"
#include "rtc.h"

#define NJ RTW_MAX_JOINTS

/* ---- the fake daemon ------------------------------------------------ */

typedef struct fake {
	int fd;
	int port;
	struct sockaddr_in peer; /* the library's socket */
	rtw_arena arena;
	uint8_t buf[RTW_MAX_DATAGRAM + 1];
	size_t len;
} fake;

static fake F;

/* Bind 127.0.0.1:port (0: any free port). */
static void fake_open_port(fake *f, int port)
{
	struct sockaddr_in a;
	socklen_t al = sizeof a;

	memset(f, 0, sizeof *f);
	f->fd = socket(AF_INET, SOCK_DGRAM | SOCK_CLOEXEC, 0);
	assert_true(f->fd >= 0);
	memset(&a, 0, sizeof a);
	a.sin_family = AF_INET;
	a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
	a.sin_port = htons((uint16_t)port);
	assert_int_equal(bind(f->fd, (struct sockaddr *)&a, sizeof a), 0);
	assert_int_equal(getsockname(f->fd, (struct sockaddr *)&a, &al), 0);
	f->port = ntohs(a.sin_port);
}

static void fake_open(fake *f) { fake_open_port(f, 0); }

static void fake_close(fake *f) { close(f->fd); }

/* Receive one datagram within timeout_ms and decode it; NULL on timeout. */
static rtw_packet *fake_recv(fake *f, int timeout_ms)
{
	struct pollfd pfd = {f->fd, POLLIN, 0};
	socklen_t al = sizeof f->peer;
	rtw_packet *p;

	if (poll(&pfd, 1, timeout_ms) <= 0)
		return NULL;
	ssize_t n = recvfrom(f->fd, f->buf, sizeof f->buf, 0, (struct sockaddr *)&f->peer, &al);
	assert_true(n > 0);
	f->len = (size_t)n;
	rtw_reject r = rtw_decode(&f->arena, f->buf, f->len, &p);
	if (r != RTW_OK)
		fail_msg("the library sent a datagram refused as '%s'", rtw_reject_name(r));
	return p;
}

static void fake_send_raw(fake *f, const uint8_t *d, size_t len)
{
	assert_int_equal(sendto(f->fd, d, len, 0, (struct sockaddr *)&f->peer, sizeof f->peer),
			 (ssize_t)len);
}

static void fake_send(fake *f, const rtw_packet *p)
{
	uint8_t b[RTW_MAX_DATAGRAM];
	size_t len = rtw_encode(p, b, sizeof b);
	assert_true(len > 0);
	fake_send_raw(f, b, len);
}

typedef struct dgrams {
	int n;
	size_t len[32];
	uint8_t buf[32][RTW_MAX_DATAGRAM];
} dgrams;

static int collect(void *ctx, const uint8_t *d, size_t len)
{
	dgrams *g = ctx;
	assert_true(g->n < 32);
	memcpy(g->buf[g->n], d, len);
	g->len[g->n++] = len;
	return 0;
}

/* ---- a skeleton ----------------------------------------------------- */

static uint64_t rng = 0x2545f4914f6cdd1dull;

static uint64_t rnd64(void)
{
	uint64_t z = (rng += 0x9e3779b97f4a7c15ull);
	z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
	z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
	return z ^ (z >> 31);
}

static float rndf(void) { return (float)((double)(rnd64() >> 11) * 0x1.0p-53 * 2.0 - 1.0); }

static char names[NJ][RTW_MAX_NAME + 1];
static const char *namep[NJ];
static int parents[NJ];
static float offsets[NJ][3];
static const char *orders[NJ];
static unsigned char haspos[NJ];
static char stream63[RTW_MAX_NAME + 1];

static void make_skeleton(rtc_skeleton *sk)
{
	for (int j = 0; j < NJ; j++) {
		snprintf(names[j], sizeof names[j], "j%03d", j);
		memset(names[j] + 4, 'a' + j % 26, RTW_MAX_NAME - 4);
		names[j][RTW_MAX_NAME] = 0;
		namep[j] = names[j];
		parents[j] = j - 1;
		for (int k = 0; k < 3; k++)
			offsets[j][k] = j ? rndf() * 10 : 0;
		orders[j] = j % 2 ? "ZXY" : "ZYX";
		haspos[j] = j == 0;
	}
	memset(stream63, 's', RTW_MAX_NAME);
	stream63[RTW_MAX_NAME] = 0;
	memset(sk, 0, sizeof *sk);
	sk->njoints = NJ;
	sk->names = namep;
	sk->parents = parents;
	sk->offsets = (const float(*)[3])offsets;
	sk->units = RTC_UNITS_CMU;
	sk->up = RTC_UP_Y;
	sk->frame_time = 1.0 / 120;
	sk->rotation_order = orders;
	sk->has_position = haspos;
}

/* Receive an announcement's parts until it is complete. */
static void expect_announce(fake *f, rtc_sender *s, rtw_asm *a)
{
	rtw_asm_reset(a);
	for (;;) {
		rtw_packet *p = fake_recv(f, 2000);
		assert_non_null(p);
		assert_int_equal(p->body_case, RETARGETD__V1__PACKET__BODY_ANNOUNCE);
		assert_true(f->len <= RTW_MAX_DATAGRAM);
		rtw_asm_result r = rtw_asm_add(a, p);
		if (r == RTW_ASM_COMPLETE)
			break;
		assert_int_equal(r, RTW_ASM_PARTIAL);
	}
	assert_string_equal(a->stream, stream63);
	assert_true(a->session == rtc_sender_session(s));
	assert_int_equal(a->skeleton_hash, rtc_sender_skeleton_hash(s));
	assert_int_equal(a->units, RTC_UNITS_CMU);
	assert_true(a->frame_time == (float)(1.0 / 120));
	assert_true(a->has_layout);
	for (int j = 0; j < NJ; j++) {
		assert_string_equal(a->names[j], names[j]);
		assert_int_equal(a->parents[j], parents[j]);
		assert_memory_equal(a->offsets[j], offsets[j], 12);
		assert_string_equal(a->rot_order[j], orders[j]);
		assert_int_equal(a->has_position[j], haspos[j]);
	}
}

static void expect_nothing(fake *f, int ms)
{
	struct pollfd pfd = {f->fd, POLLIN, 0};
	assert_int_equal(poll(&pfd, 1, ms), 0);
}

/* ---- sender --------------------------------------------------------- */

static void test_sender_frames(void **state)
{
	(void)state;
	static rtw_asm a;
	static float pos[NJ][3];
	rtc_skeleton sk;
	rtc_sender *s;
	rtc_err err;

	make_skeleton(&sk);
	fake_open(&F);
	assert_int_equal(rtc_sender_open(&s, "127.0.0.1", F.port, stream63, &sk, &err), 0);
	assert_true(rtc_sender_session(s) != 0);
	expect_announce(&F, s, &a);
	assert_int_equal(a.skeleton_hash,
			 rtw_skeleton_hash(NJ, namep, parents, (const float(*)[3])offsets));

	for (int seq = 0; seq < 3; seq++) {
		for (int j = 0; j < NJ; j++)
			for (int k = 0; k < 3; k++)
				pos[j][k] = rndf() * 100;
		assert_int_equal(rtc_sender_send(s, (const float(*)[3])pos, 1000 + seq, &err), 0);
		rtw_asm_reset(&a);
		int parts = 0;
		rtw_asm_result r;
		do {
			rtw_packet *p = fake_recv(&F, 2000);
			assert_non_null(p);
			assert_int_equal(p->body_case, RETARGETD__V1__PACKET__BODY_FRAME);
			assert_true(F.len <= RTW_MAX_DATAGRAM);
			parts++;
			r = rtw_asm_add(&a, p);
		} while (r == RTW_ASM_PARTIAL);
		assert_int_equal(r, RTW_ASM_COMPLETE);
		assert_int_equal(parts, 2); /* 128 joints do not fit one datagram */
		assert_true(a.sequence == (uint64_t)seq);
		assert_true(a.session == rtc_sender_session(s));
		assert_true(a.capture_ns == 1000 + seq);
		assert_int_equal(a.skeleton_hash, rtc_sender_skeleton_hash(s));
		assert_memory_equal(a.pos, pos, sizeof pos);
	}
	/* RTC_NOW: the monotonic clock */
	int64_t before = rtc_now_ns();
	assert_int_equal(rtc_sender_send(s, (const float(*)[3])pos, RTC_NOW, &err), 0);
	rtw_packet *p = fake_recv(&F, 2000);
	assert_non_null(p);
	assert_true(p->frame->capture_ns >= before && p->frame->capture_ns <= rtc_now_ns());
	assert_non_null(fake_recv(&F, 2000));

	/* a NaN is refused and uses no sequence number */
	pos[77][1] = NAN;
	assert_int_equal(rtc_sender_send(s, (const float(*)[3])pos, 0, &err), RTC_ERR_INVALID);
	assert_non_null(strstr(err.msg, "joint 77"));
	assert_true(rtc_sender_next_sequence(s) == 4);
	expect_nothing(&F, 50);

	/* a new session starts at 0 and announces */
	uint64_t old = rtc_sender_session(s);
	assert_int_equal(rtc_sender_new_session(s, &err), 0);
	assert_true(rtc_sender_session(s) != old);
	assert_true(rtc_sender_next_sequence(s) == 0);
	expect_announce(&F, s, &a);

	rtc_sender_stats st;
	rtc_sender_get_stats(s, &st);
	assert_true(st.frames == 4 && st.announces == 2);
	rtc_sender_close(s);
	fake_close(&F);
}

/* ---- distances ------------------------------------------------------ */

static void test_sender_distances(void **state)
{
	(void)state;
	static rtw_asm a;
	static rtc_distance m[RTC_MAX_DIST_PAIRS + 1];
	static unsigned char seen[RTC_MAX_DIST_PAIRS];
	rtc_skeleton sk;
	rtc_sender *s;
	rtc_err err;
	const float anchors[3][3] = {{-3, 0.5f, -3}, {3, 2.5f, -3}, {0, 1, 3}};

	make_skeleton(&sk);
	fake_open(&F);
	assert_int_equal(rtc_sender_open(&s, "127.0.0.1", F.port, stream63, &sk, &err), 0);
	rtc_sender_set_announce_interval(s, 0);
	expect_announce(&F, s, &a);
	assert_int_equal(a.nanchors, 0);
	/* anchors: announced at once, in every part */
	assert_int_equal(rtc_sender_set_anchors(s, 3, anchors, &err), 0);
	rtw_asm_reset(&a);
	for (rtw_asm_result r = RTW_ASM_PARTIAL; r == RTW_ASM_PARTIAL;) {
		rtw_packet *p = fake_recv(&F, 2000);
		assert_non_null(p);
		assert_int_equal(p->body_case, RETARGETD__V1__PACKET__BODY_ANNOUNCE);
		assert_int_equal(p->announce->n_anchors, 9);
		r = rtw_asm_add(&a, p);
	}
	assert_int_equal(a.nanchors, 3);
	assert_memory_equal(a.anchors, anchors, sizeof anchors);

	/* 600 pairs: several parts, every pair once */
	const int n = 600;
	for (int i = 0; i < n; i++) {
		m[i].a = (unsigned)(i % NJ);
		m[i].b = i % 5 == 0 ? RTC_ANCHOR_NODE(i % 3) : (unsigned)((i + 1 + i / NJ) % NJ);
		if (m[i].b == m[i].a)
			m[i].b = (m[i].a + 1) % NJ;
		m[i].d = (float)i / 8;
		m[i].confidence = (float)(i % 11) / 10;
	}
	assert_true(rtc_sender_next_sequence(s) == 0);
	assert_int_equal(rtc_sender_send_distances(s, m, n, 4242, &err), 0);
	memset(seen, 0, sizeof seen);
	int parts = 0, nparts = -1, got = 0;
	while (nparts < 0 || parts < nparts) {
		rtw_packet *p = fake_recv(&F, 2000);
		assert_non_null(p);
		assert_int_equal(p->body_case, RETARGETD__V1__PACKET__BODY_DISTANCES);
		const Retargetd__V1__DistanceFrame *df = p->distances;
		assert_true(F.len <= RTW_MAX_DATAGRAM);
		assert_true(df->sequence == 0 && df->capture_ns == 4242);
		assert_true(df->session == rtc_sender_session(s));
		assert_int_equal(df->skeleton_hash, rtc_sender_skeleton_hash(s));
		assert_int_equal(df->part, parts);
		nparts = (int)df->parts;
		/* parts are consecutive pair ranges: find where this one starts */
		int at = got;
		for (size_t i = 0; i < df->n_node_a; i++, got++) {
			assert_true(at + (int)i < n);
			const rtc_distance *e = &m[at + i];
			assert_int_equal(df->node_a[i], e->a);
			assert_int_equal(df->node_b[i], e->b);
			assert_true(df->distance[i] == e->d && df->confidence[i] == e->confidence);
			seen[at + i]++;
		}
		parts++;
	}
	assert_int_equal(got, n);
	assert_true(nparts > 3);
	for (int i = 0; i < n; i++)
		assert_int_equal(seen[i], 1);
	/* nothing measured: one part of no pair; the sequence goes on */
	assert_int_equal(rtc_sender_send_distances(s, m, 0, RTC_NOW, &err), 0);
	rtw_packet *p = fake_recv(&F, 2000);
	assert_non_null(p);
	assert_true(p->distances->sequence == 1 && p->distances->n_node_a == 0 &&
		    p->distances->parts == 1);

	/* refused, no sequence number used: a node past the skeleton, an
	 * anchor not set, a == b, negative, NaN, confidence > 1, too many */
	static const struct {
		unsigned a, b;
		float d, c;
	} bad[] = {
		{NJ, 1, 1, 1},   {0, NJ, 1, 1},    {0, RTC_ANCHOR_NODE(3), 1, 1},
		{5, 5, 1, 1},    {0, 1, -1, 1},    {0, 1, NAN, 1},
		{0, 1, 1, 1.5f}, {0, 1, 1, -0.1f}, {0, 1, INFINITY, 1},
	};
	for (size_t k = 0; k < sizeof bad / sizeof bad[0]; k++) {
		rtc_distance e[2] = {{0, 1, 2, 1}, {bad[k].a, bad[k].b, bad[k].d, bad[k].c}};
		assert_int_equal(rtc_sender_send_distances(s, e, 2, RTC_NOW, &err),
				 RTC_ERR_INVALID);
		assert_non_null(strstr(err.msg, "distance 1"));
	}
	assert_int_equal(rtc_sender_send_distances(s, m, RTC_MAX_DIST_PAIRS + 1, RTC_NOW, &err),
			 RTC_ERR_LIMIT);
	assert_true(rtc_sender_next_sequence(s) == 2);
	expect_nothing(&F, 50);
	/* anchors: too many, not finite */
	static float many[RTC_MAX_ANCHORS + 1][3];
	assert_int_equal(rtc_sender_set_anchors(s, RTC_MAX_ANCHORS + 1, many, &err), RTC_ERR_LIMIT);
	many[0][1] = NAN;
	assert_int_equal(rtc_sender_set_anchors(s, 1, many, &err), RTC_ERR_INVALID);
	expect_nothing(&F, 50);
	rtc_sender_close(s);
	fake_close(&F);
}

static void send_announce_request(fake *f, const char *stream)
{
	rtw_packet pk;
	Retargetd__V1__AnnounceRequest ar = RETARGETD__V1__ANNOUNCE_REQUEST__INIT;
	rtw_packet_init(&pk);
	ar.stream = (char *)stream;
	pk.body_case = RETARGETD__V1__PACKET__BODY_ANNOUNCE_REQUEST;
	pk.announce_request = &ar;
	fake_send(f, &pk);
}

static void test_sender_announce_request(void **state)
{
	(void)state;
	static rtw_asm a;
	static float pos[NJ][3];
	rtc_skeleton sk;
	rtc_sender *s;
	rtc_err err;

	make_skeleton(&sk);
	fake_open(&F);
	assert_int_equal(rtc_sender_open(&s, NULL, F.port, stream63, &sk, &err), 0);
	rtc_sender_set_announce_interval(s, 0); /* only on request */
	expect_announce(&F, s, &a);

	/* a request for our stream: announced again, at once */
	send_announce_request(&F, stream63);
	assert_int_equal(rtc_sender_poll(s, 2000, &err), 1);
	expect_announce(&F, s, &a);

	/* another stream's request, and garbage: ignored */
	send_announce_request(&F, "someone-else");
	fake_send_raw(&F, (const uint8_t *)"\xff\xff\xff", 3);
	usleep(20000);
	assert_int_equal(rtc_sender_poll(s, 0, &err), 0);
	expect_nothing(&F, 50);

	/* a request that arrives between frames is answered before the
	 * next frame goes out (after the 100 ms guard since the last one) */
	usleep(120000);
	send_announce_request(&F, stream63);
	usleep(20000);
	assert_int_equal(rtc_sender_send(s, (const float(*)[3])pos, 5, &err), 0);
	expect_announce(&F, s, &a);
	rtw_packet *p = fake_recv(&F, 2000);
	assert_non_null(p);
	assert_int_equal(p->body_case, RETARGETD__V1__PACKET__BODY_FRAME);
	assert_non_null(fake_recv(&F, 2000));

	/* a burst of requests within 100 ms gets one announcement */
	usleep(120000);
	for (int i = 0; i < 5; i++)
		send_announce_request(&F, stream63);
	usleep(20000);
	assert_int_equal(rtc_sender_poll(s, 0, &err), 1);
	expect_announce(&F, s, &a);
	expect_nothing(&F, 50);

	/* periodic announcements */
	rtc_sender_set_announce_interval(s, 0.2);
	int64_t t0 = rtc_now_ns();
	while (rtc_now_ns() - t0 < 1000000000LL) {
		assert_true(rtc_sender_poll(s, 50, &err) >= 0);
		struct pollfd pfd = {F.fd, POLLIN, 0};
		if (poll(&pfd, 1, 0) > 0)
			break;
	}
	expect_announce(&F, s, &a);
	assert_true(rtc_now_ns() - t0 >= 150000000LL);

	rtc_sender_stats st;
	rtc_sender_get_stats(s, &st);
	assert_true(st.announce_requests == 7);
	assert_true(st.dropped >= 2);
	rtc_sender_close(s);
	fake_close(&F);
}

static void test_sender_bad_input(void **state)
{
	(void)state;
	rtc_skeleton sk;
	rtc_sender *s = (rtc_sender *)1;
	rtc_err err;
	static char longname[80];

	make_skeleton(&sk);
	fake_open(&F);
	assert_int_equal(rtc_sender_open(&s, "127.0.0.1", F.port, "", &sk, &err), RTC_ERR_INVALID);
	assert_null(s);
	memset(longname, 'x', 64);
	assert_int_equal(rtc_sender_open(&s, "127.0.0.1", F.port, longname, &sk, &err),
			 RTC_ERR_INVALID);
	namep[5] = longname;
	assert_int_equal(rtc_sender_open(&s, "127.0.0.1", F.port, "a", &sk, &err), RTC_ERR_LIMIT);
	namep[5] = names[4];
	assert_int_equal(rtc_sender_open(&s, "127.0.0.1", F.port, "a", &sk, &err), RTC_ERR_INVALID);
	assert_non_null(strstr(err.msg, "both named"));
	namep[5] = names[5];
	parents[5] = 5;
	assert_int_equal(rtc_sender_open(&s, "127.0.0.1", F.port, "a", &sk, &err), RTC_ERR_INVALID);
	assert_non_null(strstr(err.msg, "parent 5"));
	parents[5] = 4;
	offsets[3][0] = INFINITY;
	assert_int_equal(rtc_sender_open(&s, "127.0.0.1", F.port, "a", &sk, &err), RTC_ERR_INVALID);
	offsets[3][0] = 0;
	sk.njoints = NJ + 1;
	assert_int_equal(rtc_sender_open(&s, "127.0.0.1", F.port, "a", &sk, &err), RTC_ERR_LIMIT);
	sk.njoints = NJ;
	orders[2] = "ZZX";
	assert_int_equal(rtc_sender_open(&s, "127.0.0.1", F.port, "a", &sk, &err), RTC_ERR_INVALID);
	orders[2] = "ZXY";
	assert_int_equal(rtc_sender_open(&s, "no-such-host.invalid", F.port, "a", &sk, &err),
			 RTC_ERR_RESOLVE);
	/* nothing reached the daemon */
	expect_nothing(&F, 20);
	fake_close(&F);

	/* nobody listening is not an error */
	fake_open(&F);
	int port = F.port;
	fake_close(&F);
	static float pos[NJ][3];
	assert_int_equal(rtc_sender_open(&s, "127.0.0.1", port, "a", &sk, &err), 0);
	for (int i = 0; i < 5; i++) {
		assert_int_equal(rtc_sender_send(s, (const float(*)[3])pos, 0, &err), 0);
		usleep(2000);
	}
	rtc_sender_stats st;
	rtc_sender_get_stats(s, &st);
	assert_true(st.frames == 5);
	assert_true(st.refused > 0);
	rtc_sender_close(s);

	/* host:port parsing */
	char host[64] = "127.0.0.1";
	int p = 7650;
	assert_int_equal(rtc_parse_hostport("example.org:9000", host, sizeof host, &p, &err), 0);
	assert_string_equal(host, "example.org");
	assert_int_equal(p, 9000);
	assert_int_equal(rtc_parse_hostport(":7000", host, sizeof host, &p, &err), 0);
	assert_string_equal(host, "example.org");
	assert_int_equal(p, 7000);
	assert_int_equal(rtc_parse_hostport("7001", host, sizeof host, &p, &err), 0);
	assert_int_equal(p, 7001);
	assert_int_equal(rtc_parse_hostport("[::1]:7002", host, sizeof host, &p, &err), 0);
	assert_string_equal(host, "::1");
	assert_int_equal(p, 7002);
	assert_int_equal(rtc_parse_hostport("::1", host, sizeof host, &p, &err), 0);
	assert_string_equal(host, "::1");
	assert_int_equal(rtc_parse_hostport("localhost", host, sizeof host, &p, &err), 0);
	assert_string_equal(host, "localhost");
	assert_int_equal(p, 7002);
	assert_int_equal(rtc_parse_hostport("h:0", host, sizeof host, &p, &err), RTC_ERR_INVALID);
	assert_int_equal(rtc_parse_hostport("h:70000", host, sizeof host, &p, &err), RTC_ERR_INVALID);
	assert_int_equal(rtc_parse_hostport("h:x", host, sizeof host, &p, &err), RTC_ERR_INVALID);
	assert_non_null(strstr(err.msg, "port 'x'"));
	rtc_units u;
	assert_int_equal(rtc_units_parse("cmu", &u), 0);
	assert_int_equal(u, RTC_UNITS_CMU);
	assert_true(fabs(rtc_units_metres(u) - 0.056444) < 1e-6);
	assert_int_equal(rtc_units_parse("centimeters", &u), 0);
	assert_int_equal(u, RTC_UNITS_CENTIMETRES);
	assert_int_equal(rtc_units_parse("furlongs", &u), -1);
}

/* ---- subscriber ----------------------------------------------------- */

/* Run the subscriber until an event of type want (or fail). */
static const rtc_event *sub_until(rtc_subscriber *s, rtc_event_type want, int ms)
{
	static rtc_event ev;
	rtc_err err;
	int64_t end = rtc_now_ns() + (int64_t)ms * 1000000;

	while (rtc_now_ns() < end) {
		int rc = rtc_subscriber_next(s, 20, &ev, &err);
		assert_true(rc >= 0);
		if (rc == 1 && ev.type == want)
			return &ev;
	}
	fail_msg("no event %d within %d ms", want, ms);
	return NULL;
}

/* Drive the subscriber while waiting for its next Subscribe at the fake. */
static rtw_packet *sub_expect_subscribe(rtc_subscriber *s, int ms)
{
	rtc_event ev;
	rtc_err err;
	int64_t end = rtc_now_ns() + (int64_t)ms * 1000000;

	while (rtc_now_ns() < end) {
		rtw_packet *p = fake_recv(&F, 0);
		if (p) {
			assert_int_equal(p->body_case, RETARGETD__V1__PACKET__BODY_SUBSCRIBE);
			assert_true(F.len >= RTW_SUBSCRIBE_MIN);
			return p;
		}
		assert_true(rtc_subscriber_next(s, 10, &ev, &err) >= 0);
	}
	fail_msg("no Subscribe within %d ms", ms);
	return NULL;
}

static void send_cookie(uint64_t c, uint32_t hb)
{
	rtw_packet pk;
	Retargetd__V1__Cookie ck = RETARGETD__V1__COOKIE__INIT;
	rtw_packet_init(&pk);
	ck.cookie = c;
	ck.heartbeat_ms = hb;
	pk.body_case = RETARGETD__V1__PACKET__BODY_COOKIE;
	pk.cookie = &ck;
	fake_send(&F, &pk);
}

static Retargetd__V1__Joint tj[NJ];
static Retargetd__V1__Joint *tjp[NJ];
static char *torders[NJ];
static protobuf_c_boolean thaspos[NJ], thasend[NJ];
static float tend[NJ * 3];
static uint32_t thash;

static void split_target(dgrams *g)
{
	rtw_packet pk;
	Retargetd__V1__TargetSkeleton tg = RETARGETD__V1__TARGET_SKELETON__INIT;

	for (int j = 0; j < NJ; j++) {
		retargetd__v1__joint__init(&tj[j]);
		tj[j].name = names[j];
		tj[j].parent = parents[j];
		tj[j].ox = offsets[j][0];
		tj[j].oy = offsets[j][1];
		tj[j].oz = offsets[j][2];
		tjp[j] = &tj[j];
		torders[j] = (char *)orders[j];
		thaspos[j] = haspos[j];
		thasend[j] = j == NJ - 1;
		for (int k = 0; k < 3; k++)
			tend[3 * j + k] = thasend[j] ? 1.0f + (float)k : 0;
	}
	thash = rtw_skeleton_hash(NJ, namep, parents, (const float(*)[3])offsets);
	rtw_packet_init(&pk);
	tg.stream = stream63;
	tg.skeleton_hash = thash;
	tg.units = RETARGETD__V1__UNITS__UNITS_CMU;
	tg.njoints = NJ;
	tg.n_joints = NJ;
	tg.joints = tjp;
	tg.n_rotation_order = NJ;
	tg.rotation_order = torders;
	tg.n_has_position = NJ;
	tg.has_position = thaspos;
	tg.frame_time = 1.0f / 120;
	tg.n_has_end = NJ;
	tg.has_end = thasend;
	tg.n_end_offsets = 3 * NJ;
	tg.end_offsets = tend;
	pk.body_case = RETARGETD__V1__PACKET__BODY_TARGET;
	pk.target = &tg;
	g->n = 0;
	assert_int_equal(rtw_split(&pk, collect, g), 0);
}

static float prot[NJ * 4], ppos[NJ * 3];

static void split_pose(dgrams *g, uint64_t seq, uint32_t hash)
{
	rtw_packet pk;
	Retargetd__V1__Pose po = RETARGETD__V1__POSE__INIT;
	Retargetd__V1__SolverFigures sf = RETARGETD__V1__SOLVER_FIGURES__INIT;

	for (int i = 0; i < NJ * 4; i++)
		prot[i] = rndf();
	for (int i = 0; i < NJ * 3; i++)
		ppos[i] = rndf() * 50;
	rtw_packet_init(&pk);
	po.stream = stream63;
	po.skeleton_hash = hash;
	po.sequence = seq;
	po.session = 77;
	po.capture_ns = 11;
	po.receive_ns = 22;
	po.publish_ns = 33;
	po.njoints = NJ;
	po.root_x = 1;
	po.root_y = 2;
	po.root_z = 3;
	po.n_rotations = 4 * NJ;
	po.rotations = prot;
	po.n_positions = 3 * NJ;
	po.positions = ppos;
	sf.iterations = 9;
	sf.stress = 0.5f;
	sf.solve_us = 250;
	sf.converged = 1;
	po.solver = &sf;
	pk.body_case = RETARGETD__V1__PACKET__BODY_POSE;
	pk.pose = &po;
	g->n = 0;
	assert_int_equal(rtw_split(&pk, collect, g), 0);
}

static void test_subscriber_flow(void **state)
{
	(void)state;
	static dgrams tg, old, cur;
	rtc_skeleton sk;
	rtc_subscriber *s;
	rtc_err err;
	const rtc_event *ev;
	rtw_packet *p;
	const char *streams[] = {stream63};

	make_skeleton(&sk);
	fake_open(&F);
	assert_int_equal(rtc_subscriber_open(&s, "127.0.0.1", F.port, streams, 1,
					     RTC_CONTENT_ROTATIONS | RTC_CONTENT_POSITIONS, &err),
			 0);
	assert_false(rtc_subscriber_verified(s));

	/* the first Subscribe: padded, no cookie */
	p = sub_expect_subscribe(s, 2000);
	assert_true(p->subscribe->cookie == 0);
	assert_int_equal(p->subscribe->client_version, 1);
	assert_int_equal(p->subscribe->n_streams, 1);
	assert_string_equal(p->subscribe->streams[0], stream63);
	assert_int_equal(p->subscribe->content, 3);

	/* no answer: it asks again (about every second) */
	p = sub_expect_subscribe(s, 2500);
	assert_true(p->subscribe->cookie == 0);

	/* the cookie is echoed at once; then heartbeats every 300 / 3 ms */
	send_cookie(0xc00c1e5eedull, 300);
	ev = sub_until(s, RTC_EV_COOKIE, 2000);
	assert_true(rtc_subscriber_verified(s));
	assert_int_equal(rtc_subscriber_heartbeat_ms(s), 300);
	p = fake_recv(&F, 1000);
	assert_non_null(p);
	assert_true(p->subscribe->cookie == 0xc00c1e5eedull);
	assert_true(F.len >= RTW_SUBSCRIBE_MIN);
	int64_t t0 = rtc_now_ns();
	for (int i = 0; i < 3; i++) {
		p = sub_expect_subscribe(s, 1000);
		assert_true(p->subscribe->cookie == 0xc00c1e5eedull);
		assert_false(p->subscribe->resend_targets);
	}
	double per = (double)(rtc_now_ns() - t0) / 3e6;
	assert_true(per > 60 && per < 400); /* 100 ms, on a loaded machine */

	/* the target skeleton, split, in reverse order with a duplicate */
	split_target(&tg);
	assert_true(tg.n >= 2);
	for (int i = tg.n - 1; i >= 0; i--) {
		fake_send_raw(&F, tg.buf[i], tg.len[i]);
		if (i == tg.n - 2)
			fake_send_raw(&F, tg.buf[i], tg.len[i]);
	}
	ev = sub_until(s, RTC_EV_TARGET, 2000);
	const rtc_target *t = ev->target;
	assert_string_equal(t->stream, stream63);
	assert_int_equal(t->njoints, NJ);
	assert_int_equal(t->skeleton_hash, thash);
	assert_int_equal(t->units, RTC_UNITS_CMU);
	assert_true(fabs(t->frame_time - 1.0 / 120) < 1e-7);
	for (int j = 0; j < NJ; j++) {
		assert_string_equal(t->names[j], names[j]);
		assert_int_equal(t->parents[j], parents[j]);
		assert_memory_equal(t->offsets[j], offsets[j], 12);
		assert_string_equal(t->rotation_order[j], orders[j]);
		assert_int_equal(t->has_position[j], haspos[j]);
		assert_int_equal(t->has_end[j], j == NJ - 1);
	}
	assert_true(t->end_offsets[NJ - 1][2] == 3.0f);
	assert_ptr_equal(rtc_subscriber_target(s, stream63), t);

	/* a 128-joint pose, split in 3, shuffled: last part first, then a
	 * late part of the previous pose, a duplicate, the rest */
	split_pose(&old, 41, thash);
	split_pose(&cur, 42, thash);
	assert_int_equal(cur.n, 3);
	fake_send_raw(&F, cur.buf[2], cur.len[2]);
	fake_send_raw(&F, old.buf[0], old.len[0]);
	fake_send_raw(&F, cur.buf[2], cur.len[2]);
	fake_send_raw(&F, cur.buf[0], cur.len[0]);
	fake_send_raw(&F, cur.buf[1], cur.len[1]);
	ev = sub_until(s, RTC_EV_POSE, 2000);
	const rtc_pose *po = ev->pose;
	assert_string_equal(po->stream, stream63);
	assert_true(po->sequence == 42 && po->session == 77);
	assert_true(po->capture_ns == 11 && po->receive_ns == 22 && po->publish_ns == 33);
	assert_true(po->local_ns > 0 && po->local_ns <= rtc_now_ns());
	assert_int_equal(po->njoints, NJ);
	assert_int_equal(po->parts, 3);
	assert_true(po->root[0] == 1 && po->root[1] == 2 && po->root[2] == 3);
	assert_non_null(po->rotations);
	assert_non_null(po->positions);
	assert_memory_equal(po->rotations, prot, sizeof prot);
	assert_memory_equal(po->positions, ppos, sizeof ppos);
	assert_int_equal(po->solver.iterations, 9);
	assert_true(po->solver.converged && !po->solver.deadline_hit);
	assert_ptr_equal(po->target, t);
	rtc_subscriber_stats st;
	rtc_subscriber_get_stats(s, &st);
	assert_true(st.poses == 1 && st.targets == 1);
	assert_true(st.duplicates >= 2 && st.late == 1);

	/* a gap of 3 poses is counted lost */
	split_pose(&cur, 46, thash);
	for (int i = 0; i < cur.n; i++)
		fake_send_raw(&F, cur.buf[i], cur.len[i]);
	ev = sub_until(s, RTC_EV_POSE, 2000);
	assert_true(ev->pose->sequence == 46);
	rtc_subscriber_get_stats(s, &st);
	assert_true(st.lost == 3);

	/* a pose of a skeleton it does not know: no target, and the next
	 * Subscribe asks for the targets again */
	split_pose(&cur, 47, thash ^ 0x5a5a);
	for (int i = 0; i < cur.n; i++)
		fake_send_raw(&F, cur.buf[i], cur.len[i]);
	ev = sub_until(s, RTC_EV_POSE, 2000);
	assert_null(ev->pose->target);
	p = sub_expect_subscribe(s, 1000);
	assert_true(p->subscribe->resend_targets);

	/* a new cookie (the daemon restarted): echoed, and used from now on */
	send_cookie(0xbeef, 300);
	sub_until(s, RTC_EV_COOKIE, 2000);
	p = sub_expect_subscribe(s, 1000);
	assert_true(p->subscribe->cookie == 0xbeef);
	p = sub_expect_subscribe(s, 1000);
	assert_true(p->subscribe->cookie == 0xbeef);

	/* an Error is reported with its message */
	rtw_packet pk;
	Retargetd__V1__Error er = RETARGETD__V1__ERROR__INIT;
	rtw_packet_init(&pk);
	er.code = RETARGETD__V1__ERROR__CODE__UNKNOWN_STREAM;
	er.message = "stream 'x' is not announced";
	pk.body_case = RETARGETD__V1__PACKET__BODY_ERROR;
	pk.error = &er;
	fake_send(&F, &pk);
	ev = sub_until(s, RTC_EV_ERROR, 2000);
	assert_int_equal(ev->error_code, RTC_DAEMON_UNKNOWN_STREAM);
	assert_string_equal(ev->error_message, er.message);

	/* garbage from the daemon's address is counted, never fatal */
	fake_send_raw(&F, (const uint8_t *)"\x08\x02", 2);
	fake_send_raw(&F, (const uint8_t *)"\xff", 1);
	rtc_event e2;
	assert_true(rtc_subscriber_next(s, 50, &e2, &err) >= 0);
	rtc_subscriber_get_stats(s, &st);
	assert_true(st.invalid >= 2);

	/* closing unsubscribes with the cookie */
	while (fake_recv(&F, 0))
		;
	rtc_subscriber_close(s);
	p = fake_recv(&F, 1000);
	assert_non_null(p);
	assert_int_equal(p->body_case, RETARGETD__V1__PACKET__BODY_UNSUBSCRIBE);
	assert_true(p->unsubscribe->cookie == 0xbeef);
	fake_close(&F);
}

static void test_subscriber_refused(void **state)
{
	(void)state;
	rtc_subscriber *s;
	rtc_err err;
	rtw_packet *p;
	const rtc_event *ev;

	fake_open(&F);
	assert_int_equal(rtc_subscriber_open(&s, "127.0.0.1", F.port, NULL, 0, 0, &err), 0);
	p = sub_expect_subscribe(s, 2000);
	assert_int_equal(p->subscribe->n_streams, 0); /* all streams */
	assert_int_equal(p->subscribe->content, 0);
	send_cookie(5, 3000);
	sub_until(s, RTC_EV_COOKIE, 2000);
	assert_non_null(fake_recv(&F, 1000));

	rtw_packet pk;
	Retargetd__V1__Error er = RETARGETD__V1__ERROR__INIT;
	rtw_packet_init(&pk);
	er.code = RETARGETD__V1__ERROR__CODE__TOO_MANY_SUBSCRIBERS;
	er.message = "subscriber cap (64) reached";
	pk.body_case = RETARGETD__V1__PACKET__BODY_ERROR;
	pk.error = &er;
	fake_send(&F, &pk);
	ev = sub_until(s, RTC_EV_ERROR, 2000);
	assert_int_equal(ev->error_code, RTC_DAEMON_TOO_MANY_SUBSCRIBERS);
	assert_false(rtc_subscriber_verified(s));
	/* it backs off: nothing for a while (5 s), and never a pose */
	assert_true(rtc_subscriber_timeout(s) > 4000);
	rtc_subscriber_close(s);
	/* not subscribed: no Unsubscribe */
	expect_nothing(&F, 50);

	/* bad arguments */
	const char *bad[] = {"ok", ""};
	assert_int_equal(rtc_subscriber_open(&s, "127.0.0.1", F.port, bad, 2, 0, &err),
			 RTC_ERR_INVALID);
	assert_int_equal(rtc_subscriber_open(&s, "127.0.0.1", F.port, bad, 1, 8, &err),
			 RTC_ERR_INVALID);
	assert_int_equal(rtc_subscriber_open(&s, "127.0.0.1", F.port, bad, 33, 0, &err),
			 RTC_ERR_LIMIT);
	fake_close(&F);
}

/* The daemon goes away and comes back on the same port: the subscriber
 * notices "port unreachable", asks again soon, and echoes the new daemon's
 * cookie. */
static void test_subscriber_daemon_restart(void **state)
{
	(void)state;
	rtc_subscriber *s;
	rtc_err err;
	rtw_packet *p;

	fake_open(&F);
	int port = F.port;
	assert_int_equal(rtc_subscriber_open(&s, "127.0.0.1", port, NULL, 0, 0, &err), 0);
	sub_expect_subscribe(s, 2000);
	send_cookie(1111, 3000); /* heartbeats every second */
	sub_until(s, RTC_EV_COOKIE, 2000);
	assert_non_null(fake_recv(&F, 1000));

	/* the daemon stops; the next heartbeat is refused by the kernel */
	fake_close(&F);
	rtc_event ev;
	int64_t t0 = rtc_now_ns();
	while (rtc_now_ns() - t0 < 1500000000LL)
		assert_true(rtc_subscriber_next(s, 20, &ev, &err) >= 0);
	assert_true(rtc_subscriber_next(s, 50, &ev, &err) >= 0);
	rtc_subscriber_stats st;
	rtc_subscriber_get_stats(s, &st);
	assert_true(st.refused >= 1);
	assert_true(rtc_subscriber_timeout(s) <= 200);

	/* it comes back: a Subscribe with the old cookie within ~200 ms */
	fake_open_port(&F, port);
	t0 = rtc_now_ns();
	p = sub_expect_subscribe(s, 1000);
	assert_true(rtc_now_ns() - t0 < 700000000LL); /* 200 ms, loaded */
	assert_true(p->subscribe->cookie == 1111);
	send_cookie(2222, 3000);
	sub_until(s, RTC_EV_COOKIE, 2000);
	p = fake_recv(&F, 1000);
	assert_non_null(p);
	assert_true(p->subscribe->cookie == 2222);
	rtc_subscriber_close(s);
	fake_close(&F);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_sender_frames),
		cmocka_unit_test(test_sender_announce_request),
		cmocka_unit_test(test_sender_bad_input),
	    cmocka_unit_test(test_sender_distances),
		cmocka_unit_test(test_subscriber_flow),
		cmocka_unit_test(test_subscriber_refused),
		cmocka_unit_test(test_subscriber_daemon_restart),
	};

	return cmocka_run_group_tests(tests, NULL, NULL);
}
