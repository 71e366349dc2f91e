/* Unit tests for the wire helpers (proto/rt_wire.c): decode into the arena
 * and validation, encode, the skeleton hash, splitting by joint range and
 * reassembly in any order, distance frames (split by pair range, every
 * rejection) and announced anchors, that none of it uses the heap, and a
 * fuzz loop of random and mutated datagrams (run under ASan + UBSan by
 * tests/run-all).
 *
 * RTW_FUZZ_ITERS and RTW_FUZZ_SEED in the environment change the fuzz
 * loop's length and seed.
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

#include "rt_wire.h"

#define NJ RTW_MAX_JOINTS
#define MAXD 64 /* datagrams of one split message, and then some */

/* Heap allocations are counted by defining malloc and friends here (they
 * interpose for libprotobuf-c too) and forwarding to glibc's entry points;
 * not under AddressSanitizer, which brings its own allocator. */
#if defined(__GLIBC__) && !defined(__SANITIZE_ADDRESS__)
#define COUNT_ALLOCS 1
extern void *__libc_malloc(size_t size);
extern void *__libc_calloc(size_t n, size_t size);
extern void *__libc_realloc(void *p, size_t size);
extern void __libc_free(void *p);
static long heap_allocs;
void *malloc(size_t size)
{
	heap_allocs++;
	return __libc_malloc(size);
}
void *calloc(size_t n, size_t size)
{
	heap_allocs++;
	return __libc_calloc(n, size);
}
void *realloc(void *p, size_t size)
{
	heap_allocs++;
	return __libc_realloc(p, size);
}
void free(void *p) { __libc_free(p); }
#endif

/* ---- helpers --------------------------------------------------------- */

static uint64_t rng = 0x9e3779b97f4a7c15ull;

static uint64_t rnd64(void)
{
	/* splitmix64: deterministic, good enough for test inputs */
	uint64_t z = (rng += 0x9e3779b97f4a7c15ull);
	z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
	z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
	return z ^ (z >> 31);
}

static unsigned rndn(unsigned n) { return (unsigned)(rnd64() % n); }
static float rndf(void) { return (float)((double)(rnd64() >> 11) * 0x1.0p-53 * 200.0 - 100.0); }

/* A skeleton of n joints with 63-byte names, a bushy tree, random
 * offsets and a channel layout, in protobuf-c form. */
typedef struct skel {
	int n;
	char names[NJ][RTW_MAX_NAME + 1];
	const char *namep[NJ];
	int parents[NJ];
	float off[NJ][3];
	Retargetd__V1__Joint j[NJ];
	Retargetd__V1__Joint *jp[NJ];
	char *order[NJ];
	protobuf_c_boolean haspos[NJ];
	protobuf_c_boolean hasend[NJ];
	float endoff[NJ * 3];
	uint32_t hash;
} skel;

static char stream63[RTW_MAX_NAME + 1];

static void make_skel(skel *s, int n)
{
	static char *orders[] = {"ZXY", "ZYX", "XYZ", "YZX"};

	memset(s, 0, sizeof *s);
	s->n = n;
	for (int i = 0; i < n; i++) {
		snprintf(s->names[i], sizeof s->names[i], "joint%03d_", i);
		memset(s->names[i] + 9, 'a' + i % 26, RTW_MAX_NAME - 9);
		s->names[i][RTW_MAX_NAME] = 0;
		s->namep[i] = s->names[i];
		s->parents[i] = i == 0 ? -1 : (int)rndn((unsigned)i);
		for (int k = 0; k < 3; k++)
			s->off[i][k] = i ? rndf() : 0;
		if (i == 1)
			s->off[i][1] = -0.0f; /* as in CMU files; arrives as +0 */
		retargetd__v1__joint__init(&s->j[i]);
		s->j[i].name = s->names[i];
		s->j[i].parent = s->parents[i];
		s->j[i].ox = s->off[i][0];
		s->j[i].oy = s->off[i][1];
		s->j[i].oz = s->off[i][2];
		s->jp[i] = &s->j[i];
		s->order[i] = orders[i % 4];
		s->haspos[i] = i == 0;
		s->hasend[i] = i % 3 == 0;
		for (int k = 0; k < 3; k++)
			s->endoff[3 * i + k] = s->hasend[i] ? rndf() : 0;
	}
	s->hash = rtw_skeleton_hash(n, s->namep, s->parents, (const float(*)[3])s->off);
	memset(stream63, 'S', RTW_MAX_NAME);
	stream63[RTW_MAX_NAME] = 0;
}

/* Whole messages over a skeleton (the template rtw_split takes). */
typedef struct whole {
	rtw_packet pk;
	Retargetd__V1__Announce an;
	Retargetd__V1__Frame fr;
	Retargetd__V1__TargetSkeleton tg;
	Retargetd__V1__Pose po;
	Retargetd__V1__SolverFigures sf;
	float pos[NJ * 3];
	float rot[NJ * 4];
} whole;

static void whole_announce(whole *w, skel *s, uint64_t session)
{
	rtw_packet_init(&w->pk);
	retargetd__v1__announce__init(&w->an);
	w->an.stream = stream63;
	w->an.session = session;
	w->an.units = RETARGETD__V1__UNITS__UNITS_CENTIMETRES;
	w->an.up = RETARGETD__V1__UP_AXIS__UP_Z;
	w->an.njoints = (uint32_t)s->n;
	w->an.n_joints = (size_t)s->n;
	w->an.joints = s->jp;
	w->an.skeleton_hash = s->hash;
	w->an.frame_time = 1.0f / 120;
	w->an.n_rotation_order = (size_t)s->n;
	w->an.rotation_order = s->order;
	w->an.n_has_position = (size_t)s->n;
	w->an.has_position = s->haspos;
	w->pk.body_case = RETARGETD__V1__PACKET__BODY_ANNOUNCE;
	w->pk.announce = &w->an;
}

static void whole_target(whole *w, skel *s)
{
	rtw_packet_init(&w->pk);
	retargetd__v1__target_skeleton__init(&w->tg);
	w->tg.stream = stream63;
	w->tg.skeleton_hash = s->hash;
	w->tg.units = RETARGETD__V1__UNITS__UNITS_CMU;
	w->tg.njoints = (uint32_t)s->n;
	w->tg.n_joints = (size_t)s->n;
	w->tg.joints = s->jp;
	w->tg.n_rotation_order = (size_t)s->n;
	w->tg.rotation_order = s->order;
	w->tg.n_has_position = (size_t)s->n;
	w->tg.has_position = s->haspos;
	w->tg.frame_time = 1.0f / 30;
	w->tg.n_has_end = (size_t)s->n;
	w->tg.has_end = s->hasend;
	w->tg.n_end_offsets = 3 * (size_t)s->n;
	w->tg.end_offsets = s->endoff;
	w->pk.body_case = RETARGETD__V1__PACKET__BODY_TARGET;
	w->pk.target = &w->tg;
}

static void whole_frame(whole *w, skel *s, uint64_t session, uint64_t seq)
{
	rtw_packet_init(&w->pk);
	retargetd__v1__frame__init(&w->fr);
	for (int i = 0; i < 3 * s->n; i++)
		w->pos[i] = rndf();
	w->fr.stream = stream63;
	w->fr.session = session;
	w->fr.sequence = seq;
	w->fr.capture_ns = -123456789012345LL;
	w->fr.njoints = (uint32_t)s->n;
	w->fr.n_positions = 3 * (size_t)s->n;
	w->fr.positions = w->pos;
	w->fr.skeleton_hash = s->hash;
	w->pk.body_case = RETARGETD__V1__PACKET__BODY_FRAME;
	w->pk.frame = &w->fr;
}

/* content: 1 rotations, 2 positions, 3 both */
static void whole_pose(whole *w, skel *s, uint64_t session, uint64_t seq, int content)
{
	rtw_packet_init(&w->pk);
	retargetd__v1__pose__init(&w->po);
	retargetd__v1__solver_figures__init(&w->sf);
	for (int i = 0; i < 3 * s->n; i++)
		w->pos[i] = rndf();
	for (int i = 0; i < 4 * s->n; i++)
		w->rot[i] = rndf() / 100;
	w->po.stream = stream63;
	w->po.skeleton_hash = s->hash;
	w->po.sequence = seq;
	w->po.session = session;
	w->po.capture_ns = 1;
	w->po.receive_ns = 2000000000123LL;
	w->po.publish_ns = 2000000001123LL;
	w->po.njoints = (uint32_t)s->n;
	w->po.root_x = 1.5f;
	w->po.root_y = -2.5f;
	w->po.root_z = 3.25f;
	if (content & 1) {
		w->po.n_rotations = 4 * (size_t)s->n;
		w->po.rotations = w->rot;
	}
	if (content & 2) {
		w->po.n_positions = 3 * (size_t)s->n;
		w->po.positions = w->pos;
	}
	w->sf.iterations = 17;
	w->sf.stress = 0.25f;
	w->sf.solve_us = 812.5f;
	w->sf.deadline_hit = 1;
	w->sf.flips_repaired = 2;
	w->sf.converged = 1;
	w->po.solver = &w->sf;
	w->pk.body_case = RETARGETD__V1__PACKET__BODY_POSE;
	w->pk.pose = &w->po;
}

/* A whole distance frame of n pairs (the template rtw_split takes):
 * pair i joins joints i % 100 and (i + 1 + i / 100) % 128, every 7th pair
 * is a joint's range to one of the 16 anchors. */
typedef struct whole_dist {
	rtw_packet pk;
	Retargetd__V1__DistanceFrame df;
	uint32_t a[RTW_MAX_DIST_PAIRS], b[RTW_MAX_DIST_PAIRS];
	float d[RTW_MAX_DIST_PAIRS], c[RTW_MAX_DIST_PAIRS];
} whole_dist;

static void make_dist(whole_dist *w, int n, uint64_t session, uint64_t seq)
{
	rtw_packet_init(&w->pk);
	retargetd__v1__distance_frame__init(&w->df);
	for (int i = 0; i < n; i++) {
		w->a[i] = (uint32_t)(i % 100);
		w->b[i] = i % 7 == 3 ? RTW_ANCHOR_NODE + (uint32_t)(i % RTW_MAX_ANCHORS)
				     : (uint32_t)((i % 100 + 1 + i / 100) % RTW_MAX_JOINTS);
		if (w->b[i] == w->a[i])
			w->b[i] = (w->a[i] + 1) % RTW_MAX_JOINTS;
		w->d[i] = fabsf(rndf());
		w->c[i] = (float)(rnd64() % 1001) / 1000.0f;
	}
	w->df.stream = stream63;
	w->df.session = session;
	w->df.sequence = seq;
	w->df.capture_ns = -42;
	w->df.skeleton_hash = 0x12345678u;
	w->df.parts = 1;
	w->df.n_node_a = w->df.n_node_b = w->df.n_distance = w->df.n_confidence = (size_t)n;
	w->df.node_a = w->a;
	w->df.node_b = w->b;
	w->df.distance = w->d;
	w->df.confidence = w->c;
	w->pk.body_case = RETARGETD__V1__PACKET__BODY_DISTANCES;
	w->pk.distances = &w->df;
}

typedef struct dgrams {
	int n;
	size_t len[MAXD];
	uint8_t buf[MAXD][RTW_MAX_DATAGRAM];
} dgrams;

static int collect(void *ctx, const uint8_t *d, size_t len)
{
	dgrams *g = ctx;
	assert_true(len <= RTW_MAX_DATAGRAM);
	assert_true(g->n < MAXD);
	memcpy(g->buf[g->n], d, len);
	g->len[g->n++] = len;
	return 0;
}

static rtw_arena arena;

static rtw_packet *decode_ok(const uint8_t *d, size_t len)
{
	rtw_packet *p = NULL;
	rtw_reject r = rtw_decode(&arena, d, len, &p);
	if (r != RTW_OK)
		fail_msg("decode: %s", rtw_reject_name(r));
	assert_non_null(p);
	return p;
}

static rtw_reject decode_pk(const rtw_packet *p)
{
	uint8_t buf[4096];
	rtw_packet *out;
	size_t len = protobuf_c_message_get_packed_size(&p->base);
	assert_true(len <= sizeof buf);
	protobuf_c_message_pack(&p->base, buf);
	return rtw_decode(&arena, buf, len, &out);
}

static void split_into(const rtw_packet *w, dgrams *g)
{
	g->n = 0;
	assert_int_equal(rtw_split(w, collect, g), 0);
	/* every part decodes alone; ranges are consecutive and cover all */
	uint32_t next = 0, nj = 0;
	for (int i = 0; i < g->n; i++) {
		rtw_packet *p = decode_ok(g->buf[i], g->len[i]);
		uint32_t first = 0;
		size_t count = 0;
		switch (p->body_case) {
		case RETARGETD__V1__PACKET__BODY_ANNOUNCE:
			first = p->announce->first;
			count = p->announce->n_joints;
			nj = p->announce->njoints;
			break;
		case RETARGETD__V1__PACKET__BODY_TARGET:
			first = p->target->first;
			count = p->target->n_joints;
			nj = p->target->njoints;
			break;
		case RETARGETD__V1__PACKET__BODY_FRAME:
			first = p->frame->first;
			count = p->frame->n_positions / 3;
			nj = p->frame->njoints;
			break;
		case RETARGETD__V1__PACKET__BODY_POSE:
			first = p->pose->first;
			count = p->pose->n_rotations ? p->pose->n_rotations / 4
						     : p->pose->n_positions / 3;
			nj = p->pose->njoints;
			assert_int_equal(p->pose->parts, g->n);
			break;
		default: fail();
		}
		assert_int_equal(first, next);
		next += (uint32_t)count;
	}
	assert_int_equal(next, nj);
}

static void shuffle(int *ix, int n)
{
	for (int i = n - 1; i > 0; i--) {
		int k = (int)rndn((unsigned)i + 1), t = ix[i];
		ix[i] = ix[k];
		ix[k] = t;
	}
}

static rtw_asm_result feed(rtw_asm *a, const dgrams *g, int i)
{
	return rtw_asm_add(a, decode_ok(g->buf[i], g->len[i]));
}

static void check_skel_payload(const rtw_asm *a, const skel *s, int layout, int ends)
{
	assert_int_equal(a->njoints, s->n);
	for (int i = 0; i < s->n; i++) {
		assert_string_equal(a->names[i], s->names[i]);
		assert_int_equal(a->parents[i], s->parents[i]);
		for (int k = 0; k < 3; k++)
			assert_true(a->offsets[i][k] == s->off[i][k]); /* -0 == +0 */
		if (layout) {
			assert_string_equal(a->rot_order[i], s->order[i]);
			assert_int_equal(a->has_position[i], s->haspos[i] != 0);
		}
		if (ends) {
			assert_int_equal(a->has_end[i], s->hasend[i] != 0);
			assert_memory_equal(a->end_offsets[i], s->endoff + 3 * i, 12);
		}
	}
	assert_int_equal(rtw_asm_hash(a), s->hash);
}

/* ---- hash, round trips --------------------------------------------- */

static void test_hash_vectors(void **state)
{
	(void)state;
	const char *names[] = {"Hips", "Spine"};
	int par[] = {-1, 0};
	float off[2][3] = {{0, 0, 0}, {0, 10.5f, -1}};

	/* the vectors in PROTOCOL.md */
	assert_int_equal(rtw_skeleton_hash(0, names, par, (const float(*)[3])off), 0x811c9dc5u);
	assert_int_equal(rtw_skeleton_hash(2, names, par, (const float(*)[3])off), 0xe65f30eau);
	/* by hand: FNV-1a of the bytes of section 7 */
	uint8_t bytes[64];
	size_t n = 0;
	for (int j = 0; j < 2; j++) {
		memcpy(bytes + n, names[j], strlen(names[j]) + 1);
		n += strlen(names[j]) + 1;
		uint32_t v = (uint32_t)par[j];
		for (int b = 0; b < 4; b++)
			bytes[n++] = (uint8_t)(v >> (8 * b));
		for (int k = 0; k < 3; k++) {
			memcpy(&v, &off[j][k], 4);
			for (int b = 0; b < 4; b++)
				bytes[n++] = (uint8_t)(v >> (8 * b));
		}
	}
	uint32_t h = 2166136261u;
	for (size_t i = 0; i < n; i++)
		h = (h ^ bytes[i]) * 16777619u;
	assert_int_equal(h, 0xe65f30eau);
	/* -0 hashes as +0 (a proto3 encoder drops the -0 field) */
	off[1][0] = -0.0f;
	assert_int_equal(rtw_skeleton_hash(2, names, par, (const float(*)[3])off), 0xe65f30eau);
	off[1][0] = 0;
	/* every field matters */
	off[1][2] = -1.0000001f;
	assert_int_not_equal(rtw_skeleton_hash(2, names, par, (const float(*)[3])off), 0xe65f30eau);
	off[1][2] = -1;
	par[1] = 1;
	assert_int_not_equal(rtw_skeleton_hash(2, names, par, (const float(*)[3])off), 0xe65f30eau);
	par[1] = 0;
	names[1] = "Spine1";
	assert_int_not_equal(rtw_skeleton_hash(2, names, par, (const float(*)[3])off), 0xe65f30eau);
}

static void test_round_trip_small(void **state)
{
	(void)state;
	static skel s;
	static whole w;
	uint8_t buf[RTW_MAX_DATAGRAM];
	size_t len;
	rtw_packet *p;

	make_skel(&s, 3);
	/* announce */
	whole_announce(&w, &s, 0xfeedfacecafebeefull);
	len = rtw_encode(&w.pk, buf, sizeof buf);
	assert_true(len > 0);
	p = decode_ok(buf, len);
	assert_int_equal(p->body_case, RETARGETD__V1__PACKET__BODY_ANNOUNCE);
	assert_string_equal(p->announce->stream, stream63);
	assert_true(p->announce->session == 0xfeedfacecafebeefull);
	assert_int_equal(p->announce->units, RETARGETD__V1__UNITS__UNITS_CENTIMETRES);
	assert_int_equal(p->announce->up, RETARGETD__V1__UP_AXIS__UP_Z);
	assert_int_equal(p->announce->n_joints, 3);
	assert_string_equal(p->announce->joints[2]->name, s.names[2]);
	assert_int_equal(p->announce->joints[2]->parent, s.parents[2]);
	assert_true(p->announce->joints[2]->oz == s.off[2][2]);
	assert_int_equal(p->announce->skeleton_hash, s.hash);
	assert_string_equal(p->announce->rotation_order[1], "ZYX");
	/* the packet lives in the arena, not on the heap */
	assert_true((uint8_t *)p >= arena.buf && (uint8_t *)p < arena.buf + sizeof arena.buf);
	assert_true(arena.used > 0 && !arena.exhausted);
	/* too small a buffer: 0 */
	assert_int_equal(rtw_encode(&w.pk, buf, len - 1), 0);

	/* frame */
	whole_frame(&w, &s, 7, 42);
	len = rtw_encode(&w.pk, buf, sizeof buf);
	p = decode_ok(buf, len);
	assert_int_equal(p->frame->sequence, 42);
	assert_true(p->frame->capture_ns == -123456789012345LL);
	assert_memory_equal(p->frame->positions, w.pos, 9 * sizeof(float));

	/* pose */
	whole_pose(&w, &s, 7, 42, 3);
	len = rtw_encode(&w.pk, buf, sizeof buf);
	p = decode_ok(buf, len);
	assert_int_equal(p->pose->n_rotations, 12);
	assert_int_equal(p->pose->n_positions, 9);
	assert_true(p->pose->publish_ns == 2000000001123LL);
	assert_true(p->pose->root_z == 3.25f);
	assert_non_null(p->pose->solver);
	assert_int_equal(p->pose->solver->iterations, 17);
	assert_true(p->pose->solver->deadline_hit);

	/* target */
	whole_target(&w, &s);
	len = rtw_encode(&w.pk, buf, sizeof buf);
	p = decode_ok(buf, len);
	assert_int_equal(p->target->n_has_end, 3);
	assert_true(p->target->end_offsets[0] == s.endoff[0]);
	assert_true(p->target->frame_time == 1.0f / 30);

	/* subscribe, padded to the minimum */
	rtw_packet pk;
	Retargetd__V1__Subscribe sub = RETARGETD__V1__SUBSCRIBE__INIT;
	char *streams[] = {"a", stream63};
	uint8_t pad[RTW_SUBSCRIBE_MIN] = {0};
	rtw_packet_init(&pk);
	pk.body_case = RETARGETD__V1__PACKET__BODY_SUBSCRIBE;
	pk.subscribe = &sub;
	sub.n_streams = 2;
	sub.streams = streams;
	sub.content = RETARGETD__V1__CONTENT__CONTENT_ROTATIONS;
	sub.cookie = 0x0123456789abcdefull;
	sub.client_version = RTW_VERSION;
	sub.padding.data = pad;
	sub.padding.len = sizeof pad;
	len = rtw_encode(&pk, buf, sizeof buf);
	p = decode_ok(buf, len);
	assert_int_equal(p->subscribe->n_streams, 2);
	assert_string_equal(p->subscribe->streams[1], stream63);
	assert_true(p->subscribe->cookie == 0x0123456789abcdefull);

	/* cookie, announce request, unsubscribe, error */
	Retargetd__V1__Cookie ck = RETARGETD__V1__COOKIE__INIT;
	ck.cookie = ~0ull;
	ck.heartbeat_ms = 60000;
	pk.body_case = RETARGETD__V1__PACKET__BODY_COOKIE;
	pk.cookie = &ck;
	len = rtw_encode(&pk, buf, sizeof buf);
	assert_true(len <= 17); /* PROTOCOL.md: at most 17 bytes */
	p = decode_ok(buf, len);
	assert_true(p->cookie->cookie == ~0ull);
	assert_int_equal(p->cookie->heartbeat_ms, 60000);

	Retargetd__V1__AnnounceRequest ar = RETARGETD__V1__ANNOUNCE_REQUEST__INIT;
	ar.stream = "actor1";
	pk.body_case = RETARGETD__V1__PACKET__BODY_ANNOUNCE_REQUEST;
	pk.announce_request = &ar;
	len = rtw_encode(&pk, buf, sizeof buf);
	assert_string_equal(decode_ok(buf, len)->announce_request->stream, "actor1");

	Retargetd__V1__Unsubscribe un = RETARGETD__V1__UNSUBSCRIBE__INIT;
	un.cookie = 99;
	pk.body_case = RETARGETD__V1__PACKET__BODY_UNSUBSCRIBE;
	pk.unsubscribe = &un;
	len = rtw_encode(&pk, buf, sizeof buf);
	assert_true(decode_ok(buf, len)->unsubscribe->cookie == 99);

	Retargetd__V1__Error er = RETARGETD__V1__ERROR__INIT;
	er.code = RETARGETD__V1__ERROR__CODE__TOO_MANY_SUBSCRIBERS;
	er.message = "subscriber cap (64) reached";
	pk.body_case = RETARGETD__V1__PACKET__BODY_ERROR;
	pk.error = &er;
	len = rtw_encode(&pk, buf, sizeof buf);
	p = decode_ok(buf, len);
	assert_int_equal(p->error->code, RETARGETD__V1__ERROR__CODE__TOO_MANY_SUBSCRIBERS);
	assert_string_equal(p->error->message, er.message);

	/* a non-splittable body goes through rtw_split as one datagram */
	dgrams *g = calloc(1, sizeof *g);
	assert_int_equal(rtw_split(&pk, collect, g), 0);
	assert_int_equal(g->n, 1);
	assert_int_equal(g->len[0], len);
	free(g);
}

/* ---- splitting and reassembly ------------------------------------- */

static int stop_after_one(void *ctx, const uint8_t *d, size_t len)
{
	(void)d;
	(void)len;
	return ++*(int *)ctx >= 1 ? 7 : 0;
}

static void test_split_sizes(void **state)
{
	(void)state;
	static skel s;
	static whole w;
	dgrams *g = calloc(1, sizeof *g);

	make_skel(&s, NJ);
	/* the part counts PROTOCOL.md gives for 128 joints, 63-byte names */
	whole_announce(&w, &s, 1);
	split_into(&w.pk, g);
	assert_int_equal(g->n, 9);
	whole_frame(&w, &s, 1, 1);
	split_into(&w.pk, g);
	assert_int_equal(g->n, 2);
	whole_target(&w, &s);
	split_into(&w.pk, g);
	assert_int_equal(g->n, 10);
	whole_pose(&w, &s, 1, 1, 3);
	split_into(&w.pk, g);
	assert_int_equal(g->n, 3);
	whole_pose(&w, &s, 1, 1, 1);
	split_into(&w.pk, g);
	assert_int_equal(g->n, 2);
	whole_pose(&w, &s, 1, 1, 2);
	split_into(&w.pk, g);
	assert_int_equal(g->n, 2);
	/* greedy: every part but the last is close to full */
	whole_pose(&w, &s, 1, 1, 3);
	split_into(&w.pk, g);
	for (int i = 0; i + 1 < g->n; i++)
		assert_true(g->len[i] > RTW_MAX_DATAGRAM - 7 * 4 - 8);

	/* a small message is one part (parts = 1) */
	make_skel(&s, 5);
	whole_pose(&w, &s, 1, 1, 3);
	split_into(&w.pk, g);
	assert_int_equal(g->n, 1);

	/* the callback's non-zero value stops the split */
	make_skel(&s, NJ);
	whole_announce(&w, &s, 1);
	int calls = 0;
	assert_int_equal(rtw_split(&w.pk, stop_after_one, &calls), 7);
	assert_int_equal(calls, 1);

	/* a single joint that cannot fit: -1 */
	static char huge[1500];
	memset(huge, 'x', sizeof huge - 1);
	s.j[3].name = huge;
	assert_int_equal(rtw_split(&w.pk, collect, g), -1);
	s.j[3].name = s.names[3];

	/* a template that is not a whole message: -1 */
	w.an.first = 1;
	assert_int_equal(rtw_split(&w.pk, collect, g), -1);
	w.an.first = 0;
	w.an.njoints = NJ - 1;
	assert_int_equal(rtw_split(&w.pk, collect, g), -1);
	w.an.njoints = NJ;
	w.an.n_rotation_order = 3;
	assert_int_equal(rtw_split(&w.pk, collect, g), -1);
	whole_frame(&w, &s, 1, 1);
	w.fr.n_positions = 0;
	assert_int_equal(rtw_split(&w.pk, collect, g), -1);
	whole_pose(&w, &s, 1, 1, 3);
	w.po.n_positions -= 3;
	assert_int_equal(rtw_split(&w.pk, collect, g), -1);
	free(g);
}

/* Feed the parts of g in many orders — shuffled, with duplicates, with a
 * late part of an older message — and check the payload each time. */
typedef void (*check_fn)(const rtw_asm *a, const void *ctx);

static void reassemble_every_order(const dgrams *g, const dgrams *older, check_fn check,
				   const void *ctx)
{
	static rtw_asm a;
	int ix[MAXD];
	int nperm = g->n <= 3 ? 6 : 60;

	for (int perm = 0; perm < nperm; perm++) {
		for (int i = 0; i < g->n; i++)
			ix[i] = i;
		if (perm == 1)
			for (int i = 0; i < g->n; i++)
				ix[i] = g->n - 1 - i;
		else if (perm > 1)
			shuffle(ix, g->n);
		rtw_asm_reset(&a);
		int complete = 0;
		for (int i = 0; i < g->n; i++) {
			rtw_asm_result r = feed(&a, g, ix[i]);
			if (i + 1 < g->n) {
				assert_int_equal(r, RTW_ASM_PARTIAL);
			} else {
				assert_int_equal(r, RTW_ASM_COMPLETE);
				complete++;
			}
			/* a duplicate of a part already stored */
			if (perm % 2 == 0 && i > 0)
				assert_int_equal(feed(&a, g, ix[rndn((unsigned)i)]),
						 RTW_ASM_DUPLICATE);
			/* a part of an older message arriving late */
			if (older && perm % 3 == 0)
				assert_int_equal(feed(&a, older, (int)rndn((unsigned)older->n)),
						 RTW_ASM_LATE);
		}
		assert_int_equal(complete, 1);
		check(&a, ctx);
		/* once complete: all parts again are duplicates, older ones late */
		for (int i = 0; i < g->n; i++)
			assert_int_equal(feed(&a, g, i), RTW_ASM_DUPLICATE);
		if (older)
			assert_int_equal(feed(&a, older, 0), RTW_ASM_LATE);
	}
}

static skel S;
static whole W;

static void check_announce(const rtw_asm *a, const void *ctx)
{
	const whole *w = ctx;
	assert_int_equal(a->kind, RETARGETD__V1__PACKET__BODY_ANNOUNCE);
	assert_string_equal(a->stream, stream63);
	assert_true(a->session == w->an.session);
	assert_int_equal(a->skeleton_hash, S.hash);
	assert_int_equal(a->units, w->an.units);
	assert_int_equal(a->up, w->an.up);
	assert_true(a->frame_time == w->an.frame_time);
	assert_true(a->has_layout);
	check_skel_payload(a, &S, 1, 0);
}

static void check_target(const rtw_asm *a, const void *ctx)
{
	(void)ctx;
	assert_int_equal(a->kind, RETARGETD__V1__PACKET__BODY_TARGET);
	assert_int_equal(a->units, RETARGETD__V1__UNITS__UNITS_CMU);
	assert_true(a->has_ends);
	check_skel_payload(a, &S, 1, 1);
}

static void check_frame(const rtw_asm *a, const void *ctx)
{
	const whole *w = ctx;
	assert_int_equal(a->kind, RETARGETD__V1__PACKET__BODY_FRAME);
	assert_true(a->sequence == w->fr.sequence);
	assert_true(a->capture_ns == w->fr.capture_ns);
	assert_int_equal(a->skeleton_hash, S.hash);
	assert_int_equal(a->njoints, NJ);
	assert_memory_equal(a->pos, w->pos, sizeof(float) * 3 * NJ);
}

static void check_pose(const rtw_asm *a, const void *ctx)
{
	const whole *w = ctx;
	assert_int_equal(a->kind, RETARGETD__V1__PACKET__BODY_POSE);
	assert_true(a->sequence == w->po.sequence && a->session == w->po.session);
	assert_true(a->publish_ns == w->po.publish_ns && a->receive_ns == w->po.receive_ns);
	assert_true(a->root[0] == 1.5f && a->root[1] == -2.5f && a->root[2] == 3.25f);
	assert_true(a->has_solver && a->iterations == 17 && a->deadline_hit && a->converged);
	assert_true(a->stress == 0.25f && a->solve_us == 812.5f && a->flips_repaired == 2);
	assert_int_equal(a->parts, 3);
	assert_true(a->has_rot && a->has_pos);
	assert_memory_equal(a->pos, w->pos, sizeof(float) * 3 * NJ);
	assert_memory_equal(a->rot, w->rot, sizeof(float) * 4 * NJ);
}

static void test_reassemble_announce(void **state)
{
	(void)state;
	dgrams *g = calloc(1, sizeof *g);
	make_skel(&S, NJ);
	whole_announce(&W, &S, 0xabcdef);
	split_into(&W.pk, g);
	/* announcements have no order: no late parts, only replacements */
	reassemble_every_order(g, NULL, check_announce, &W);
	free(g);
}

static void test_reassemble_target(void **state)
{
	(void)state;
	dgrams *g = calloc(1, sizeof *g);
	make_skel(&S, NJ);
	whole_target(&W, &S);
	split_into(&W.pk, g);
	reassemble_every_order(g, NULL, check_target, &W);
	free(g);
}

static void test_reassemble_frame(void **state)
{
	(void)state;
	dgrams *g = calloc(1, sizeof *g), *old = calloc(1, sizeof *old);
	make_skel(&S, NJ);
	whole_frame(&W, &S, 5, 1000);
	split_into(&W.pk, old);
	whole_frame(&W, &S, 5, 1001);
	split_into(&W.pk, g);
	reassemble_every_order(g, old, check_frame, &W);
	free(g);
	free(old);
}

static void test_reassemble_pose(void **state)
{
	(void)state;
	dgrams *g = calloc(1, sizeof *g), *old = calloc(1, sizeof *old);
	make_skel(&S, NJ);
	whole_pose(&W, &S, 5, 10, 3);
	split_into(&W.pk, old);
	whole_pose(&W, &S, 5, 11, 3);
	split_into(&W.pk, g);
	reassemble_every_order(g, old, check_pose, &W);
	free(g);
	free(old);
}

static void test_asm_replace_and_mismatch(void **state)
{
	(void)state;
	static rtw_asm a;
	dgrams *g1 = calloc(1, sizeof *g1), *g2 = calloc(1, sizeof *g2);
	dgrams *g3 = calloc(1, sizeof *g3);
	make_skel(&S, NJ);

	/* a newer sequence abandons the one in progress; the old is late */
	whole_frame(&W, &S, 5, 20);
	split_into(&W.pk, g1);
	whole_frame(&W, &S, 5, 21);
	split_into(&W.pk, g2);
	rtw_asm_reset(&a);
	assert_int_equal(feed(&a, g1, 0), RTW_ASM_PARTIAL);
	assert_int_equal(feed(&a, g2, 1), RTW_ASM_PARTIAL);
	assert_int_equal(feed(&a, g1, 1), RTW_ASM_LATE);
	assert_int_equal(feed(&a, g2, 0), RTW_ASM_COMPLETE);
	assert_memory_equal(a.pos, W.pos, sizeof(float) * 3 * NJ);

	/* a new session replaces whatever the sequence */
	whole_frame(&W, &S, 6, 0);
	split_into(&W.pk, g3);
	assert_int_equal(feed(&a, g3, 1), RTW_ASM_PARTIAL);
	assert_true(a.session == 6 && a.sequence == 0);
	assert_int_equal(feed(&a, g3, 0), RTW_ASM_COMPLETE);

	/* another stream, another kind: mismatch */
	static skel s2;
	static whole w2;
	make_skel(&s2, NJ);
	whole_frame(&w2, &s2, 6, 1);
	w2.fr.stream = "other";
	split_into(&w2.pk, g1);
	assert_int_equal(feed(&a, g1, 0), RTW_ASM_MISMATCH);
	whole_pose(&w2, &s2, 6, 1, 3);
	split_into(&w2.pk, g1);
	assert_int_equal(feed(&a, g1, 0), RTW_ASM_MISMATCH);

	/* the same key with another joint count: mismatch */
	rtw_asm_reset(&a);
	whole_frame(&W, &S, 9, 3);
	split_into(&W.pk, g1);
	assert_int_equal(feed(&a, g1, 0), RTW_ASM_PARTIAL);
	make_skel(&s2, 100);
	whole_frame(&w2, &s2, 9, 3);
	split_into(&w2.pk, g2);
	assert_int_equal(feed(&a, g2, 0), RTW_ASM_MISMATCH);

	/* a pose part with other content than the first: mismatch */
	rtw_asm_reset(&a);
	whole_pose(&W, &S, 9, 3, 3);
	split_into(&W.pk, g1);
	whole_pose(&W, &S, 9, 3, 1);
	split_into(&W.pk, g2);
	assert_int_equal(feed(&a, g1, 0), RTW_ASM_PARTIAL);
	assert_int_equal(feed(&a, g2, 1), RTW_ASM_MISMATCH);

	/* an announcement whose hash lies, or whose names repeat */
	rtw_asm_reset(&a);
	whole_announce(&W, &S, 1);
	W.an.skeleton_hash = S.hash ^ 1;
	split_into(&W.pk, g1);
	for (int i = 0; i + 1 < g1->n; i++)
		assert_int_equal(feed(&a, g1, i), RTW_ASM_PARTIAL);
	assert_int_equal(feed(&a, g1, g1->n - 1), RTW_ASM_INVALID);
	assert_false(a.active);
	rtw_asm_reset(&a);
	make_skel(&s2, 4);
	s2.j[3].name = s2.names[1];
	s2.namep[3] = s2.names[1];
	s2.hash = rtw_skeleton_hash(4, s2.namep, s2.parents, (const float(*)[3])s2.off);
	whole_announce(&w2, &s2, 1);
	split_into(&w2.pk, g1);
	assert_int_equal(g1->n, 1);
	assert_int_equal(feed(&a, g1, 0), RTW_ASM_INVALID);

	/* a re-announcement with a new skeleton replaces a complete one */
	rtw_asm_reset(&a);
	make_skel(&s2, 10);
	whole_announce(&w2, &s2, 1);
	split_into(&w2.pk, g1);
	assert_int_equal(feed(&a, g1, 0), RTW_ASM_COMPLETE);
	assert_int_equal(feed(&a, g1, 0), RTW_ASM_DUPLICATE);
	make_skel(&s2, 12);
	whole_announce(&w2, &s2, 1);
	split_into(&w2.pk, g1);
	assert_int_equal(feed(&a, g1, 0), RTW_ASM_COMPLETE);
	assert_int_equal(a.njoints, 12);
	free(g1);
	free(g2);
	free(g3);
}

/* ---- rejection reasons ------------------------------------------- */

static void test_reject_bytes(void **state)
{
	(void)state;
	static uint8_t big[RTW_MAX_DATAGRAM + 1];
	uint8_t buf[RTW_MAX_DATAGRAM];
	rtw_packet *p = (rtw_packet *)1;
	static skel s;
	static whole w;

	make_skel(&s, 3);
	assert_int_equal(rtw_decode(&arena, buf, 0, &p), RTW_REJ_SIZE);
	assert_null(p);
	assert_int_equal(rtw_decode(&arena, big, sizeof big, &p), RTW_REJ_SIZE);
	/* garbage */
	for (int i = 0; i < 64; i++)
		buf[i] = (uint8_t)(0xff - i);
	/* (ff fe fd fc fb starts with a 5-byte tag: the pre-scan's "wire") */
	assert_int_equal(rtw_decode(&arena, buf, 64, &p), RTW_REJ_WIRE);
	buf[3] = 0x7c; /* a 4-byte tag of wire type 7: not protobuf */
	assert_int_equal(rtw_decode(&arena, buf, 64, &p), RTW_REJ_MALFORMED);
	buf[0] = 0x07; /* wire type 7 does not exist */
	assert_int_equal(rtw_decode(&arena, buf, 1, &p), RTW_REJ_MALFORMED);

	/* truncated, at every length */
	whole_frame(&w, &s, 1, 1);
	size_t len = rtw_encode(&w.pk, buf, sizeof buf);
	for (size_t l = 1; l < len; l++) {
		rtw_reject r = rtw_decode(&arena, buf, l, &p);
		/* a cut that falls between fields of the Packet leaves a
		 * shorter valid packet; inside the body it cannot */
		assert_int_not_equal(r, RTW_OK);
	}

	/* wrong version, no body */
	w.pk.version = 2;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_VERSION);
	w.pk.version = 0;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_VERSION);
	rtw_packet empty;
	rtw_packet_init(&empty);
	assert_int_equal(decode_pk(&empty), RTW_REJ_EMPTY);
	/* a body of a newer version (unknown field 99): no body here */
	uint8_t future[] = {0x08, 0x01, 0x9a, 0x06, 0x02, 0x08, 0x01};
	assert_int_equal(rtw_decode(&arena, future, sizeof future, &p), RTW_REJ_EMPTY);
}

static void test_reject_fields(void **state)
{
	(void)state;
	static skel s;
	static whole w;

	make_skel(&s, 4);

	/* NaN / Inf: frame positions, pose rotations / root / solver,
	 * joint offsets, end offsets, frame time */
	whole_frame(&w, &s, 1, 1);
	assert_int_equal(decode_pk(&w.pk), RTW_OK);
	w.pos[5] = NAN;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_NONFINITE);
	w.pos[5] = -INFINITY;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_NONFINITE);
	whole_pose(&w, &s, 1, 1, 3);
	assert_int_equal(decode_pk(&w.pk), RTW_OK);
	w.rot[2] = INFINITY;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_NONFINITE);
	w.rot[2] = 0;
	w.po.root_y = NAN;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_NONFINITE);
	w.po.root_y = 0;
	w.sf.stress = NAN;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_NONFINITE);
	whole_announce(&w, &s, 1);
	assert_int_equal(decode_pk(&w.pk), RTW_OK);
	s.j[2].oy = NAN;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_NONFINITE);
	s.j[2].oy = 0;
	w.an.frame_time = INFINITY;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_NONFINITE);
	w.an.frame_time = -1;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);
	whole_target(&w, &s);
	assert_int_equal(decode_pk(&w.pk), RTW_OK);
	s.endoff[4] = NAN;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_NONFINITE);
	s.endoff[4] = 0;

	/* first + count > njoints, njoints 0 or > 128 */
	whole_frame(&w, &s, 1, 1);
	w.fr.first = 2; /* 4 joints from 2 in a skeleton of 4 */
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);
	w.fr.first = 0;
	w.fr.njoints = 3;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);
	w.fr.njoints = 0;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);
	w.fr.njoints = RTW_MAX_JOINTS + 1;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);
	w.fr.njoints = RTW_MAX_JOINTS;
	assert_int_equal(decode_pk(&w.pk), RTW_OK); /* 4 of 128: a part */
	w.fr.first = RTW_MAX_JOINTS - 4;
	assert_int_equal(decode_pk(&w.pk), RTW_OK);
	w.fr.first = RTW_MAX_JOINTS - 3;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);
	w.fr.first = 0;
	w.fr.njoints = 4;
	/* positions not a multiple of 3; none at all */
	w.fr.n_positions = 11;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);
	w.fr.n_positions = 0;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);
	w.fr.n_positions = 12;
	whole_announce(&w, &s, 1);
	w.an.njoints = 129;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);
	w.an.njoints = 3;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);
	w.an.njoints = 4;

	/* pose: rotations not a multiple of 4, content covering different
	 * joint counts */
	whole_pose(&w, &s, 1, 1, 3);
	w.po.n_rotations = 15;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);
	w.po.n_rotations = 12;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);
	w.po.n_rotations = 16;
	w.po.n_positions = 13;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);
	w.po.n_positions = 0;
	assert_int_equal(decode_pk(&w.pk), RTW_OK);
	w.po.parts = RTW_MAX_JOINTS + 1;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);

	/* names: too long, empty, control characters; stream names too */
	static char n64[RTW_MAX_NAME + 2];
	memset(n64, 'n', RTW_MAX_NAME + 1);
	whole_announce(&w, &s, 1);
	s.j[1].name = n64;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);
	n64[RTW_MAX_NAME] = 0; /* 63: fine */
	assert_int_equal(decode_pk(&w.pk), RTW_OK);
	s.j[1].name = "";
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);
	s.j[1].name = "tab\there";
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);
	s.j[1].name = "Bras_gauche_\xc3\xa9paule"; /* UTF-8 is fine */
	assert_int_equal(decode_pk(&w.pk), RTW_OK);
	s.j[1].name = s.names[1];
	n64[RTW_MAX_NAME] = 'n';
	w.an.stream = n64;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);
	w.an.stream = "";
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);
	w.an.stream = "line\nbreak";
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);
	w.an.stream = stream63;

	/* parents: out of range, not before the joint, root not -1 */
	s.j[2].parent = 4;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);
	s.j[2].parent = 2;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);
	s.j[2].parent = -1;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);
	s.j[2].parent = -7;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);
	s.j[2].parent = s.parents[2];
	s.j[0].parent = 0;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);
	s.j[0].parent = -1;
	assert_int_equal(decode_pk(&w.pk), RTW_OK);
	/* a part from joint 2: its parents are global indices */
	w.an.first = 0;

	/* units, axes, rotation orders, optional arrays */
	w.an.units = 5;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);
	w.an.units = 0;
	w.an.up = 2;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);
	w.an.up = 0;
	char *bad_orders[4] = {"ZXY", "ZZY", "", "XY"};
	w.an.rotation_order = bad_orders;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);
	bad_orders[1] = "zxy";
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);
	bad_orders[1] = "ZXYX";
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);
	bad_orders[1] = "Y"; /* fewer channels are fine */
	assert_int_equal(decode_pk(&w.pk), RTW_OK);
	w.an.n_rotation_order = 3;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);
	w.an.n_rotation_order = 0;
	assert_int_equal(decode_pk(&w.pk), RTW_OK);
	w.an.n_has_position = 2;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);
	whole_target(&w, &s);
	w.tg.n_end_offsets = 9;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);
	w.tg.n_has_end = 0;
	w.tg.n_end_offsets = 0;
	assert_int_equal(decode_pk(&w.pk), RTW_OK);

	/* subscribe: shorter than 64 bytes, too many streams, bad names;
	 * cookie 0; announce request without a stream */
	rtw_packet pk;
	Retargetd__V1__Subscribe sub = RETARGETD__V1__SUBSCRIBE__INIT;
	uint8_t pad[RTW_SUBSCRIBE_MIN] = {0};
	char *streams[RTW_MAX_SUB_STREAMS + 1];
	for (int i = 0; i <= RTW_MAX_SUB_STREAMS; i++)
		streams[i] = "s";
	rtw_packet_init(&pk);
	pk.body_case = RETARGETD__V1__PACKET__BODY_SUBSCRIBE;
	pk.subscribe = &sub;
	sub.client_version = 1;
	assert_int_equal(decode_pk(&pk), RTW_REJ_SIZE);
	sub.padding.data = pad;
	sub.padding.len = RTW_SUBSCRIBE_MIN - 6 - 3;
	assert_int_equal(protobuf_c_message_get_packed_size(&pk.base), RTW_SUBSCRIBE_MIN - 1);
	assert_int_equal(decode_pk(&pk), RTW_REJ_SIZE);
	sub.padding.len++;
	assert_int_equal(decode_pk(&pk), RTW_OK);
	sub.streams = streams;
	sub.n_streams = RTW_MAX_SUB_STREAMS;
	assert_int_equal(decode_pk(&pk), RTW_OK);
	sub.n_streams++;
	assert_int_equal(decode_pk(&pk), RTW_REJ_RANGE);
	sub.n_streams = 1;
	streams[0] = "";
	assert_int_equal(decode_pk(&pk), RTW_REJ_RANGE);
	Retargetd__V1__Cookie ck = RETARGETD__V1__COOKIE__INIT;
	pk.body_case = RETARGETD__V1__PACKET__BODY_COOKIE;
	pk.cookie = &ck;
	assert_int_equal(decode_pk(&pk), RTW_REJ_RANGE);
	ck.cookie = 1;
	assert_int_equal(decode_pk(&pk), RTW_OK);
	Retargetd__V1__AnnounceRequest ar = RETARGETD__V1__ANNOUNCE_REQUEST__INIT;
	pk.body_case = RETARGETD__V1__PACKET__BODY_ANNOUNCE_REQUEST;
	pk.announce_request = &ar;
	assert_int_equal(decode_pk(&pk), RTW_REJ_RANGE);

	for (int r = 0; r <= RTW_REJ_COUNT_; r++)
		assert_non_null(rtw_reject_name((rtw_reject)r));
	assert_string_equal(rtw_reject_name(RTW_REJ_NONFINITE), "nonfinite");
	assert_string_equal(rtw_asm_result_name(RTW_ASM_LATE), "late");
}

/* ---- distance frames and anchors ---------------------------------- */

/* Split w, check every part alone (decodes, numbered, within a datagram)
 * and that the parts' pairs are w's, in order, once each. */
static void split_dist(const whole_dist *w, dgrams *g)
{
	g->n = 0;
	assert_int_equal(rtw_split(&w->pk, collect, g), 0);
	size_t next = 0;
	for (int i = 0; i < g->n; i++) {
		rtw_packet *p = decode_ok(g->buf[i], g->len[i]);
		assert_int_equal(p->body_case, RETARGETD__V1__PACKET__BODY_DISTANCES);
		const Retargetd__V1__DistanceFrame *m = p->distances;
		assert_string_equal(m->stream, w->df.stream);
		assert_true(m->session == w->df.session && m->sequence == w->df.sequence);
		assert_true(m->capture_ns == w->df.capture_ns);
		assert_int_equal(m->skeleton_hash, w->df.skeleton_hash);
		assert_int_equal(m->part, i);
		assert_int_equal(m->parts, g->n);
		size_t k = m->n_node_a;
		assert_true(next + k <= w->df.n_node_a);
		assert_memory_equal(m->node_a, w->a + next, k * sizeof(uint32_t));
		assert_memory_equal(m->node_b, w->b + next, k * sizeof(uint32_t));
		assert_memory_equal(m->distance, w->d + next, k * sizeof(float));
		assert_memory_equal(m->confidence, w->c + next, k * sizeof(float));
		next += k;
	}
	assert_int_equal(next, w->df.n_node_a);
}

static void test_distances_split(void **state)
{
	(void)state;
	static whole_dist w;
	dgrams *g = calloc(1, sizeof *g);

	/* the default suit with 4 anchors: 136 pairs + 17 x 4 ranges */
	make_dist(&w, 204, 9, 77);
	split_dist(&w, g);
	assert_int_equal(g->n, 2);
	/* greedy: every part but the last is close to full (a pair is at
	 * most 11 bytes) */
	assert_true(g->len[0] > RTW_MAX_DATAGRAM - 11);
	/* small: one part */
	make_dist(&w, 10, 9, 78);
	split_dist(&w, g);
	assert_int_equal(g->n, 1);
	/* nothing measured: still one part, a frame of no pairs */
	make_dist(&w, 0, 9, 79);
	split_dist(&w, g);
	assert_int_equal(g->n, 1);
	/* the most a frame may carry */
	make_dist(&w, RTW_MAX_DIST_PAIRS, 9, 80);
	split_dist(&w, g);
	assert_true(g->n > 20 && g->n <= RTW_MAX_DIST_PARTS);
	/* whatever `parts` the template says is replaced */
	w.df.parts = 0;
	split_dist(&w, g);
	/* templates that are not a whole frame: -1 */
	w.df.part = 1;
	assert_int_equal(rtw_split(&w.pk, collect, g), -1);
	w.df.part = 0;
	w.df.n_confidence--;
	assert_int_equal(rtw_split(&w.pk, collect, g), -1);
	w.df.n_confidence++;
	w.df.n_node_b--;
	assert_int_equal(rtw_split(&w.pk, collect, g), -1);
	w.df.n_node_b++;
	w.df.n_node_a = w.df.n_node_b = w.df.n_distance = w.df.n_confidence =
	    RTW_MAX_DIST_PAIRS + 1;
	assert_int_equal(rtw_split(&w.pk, collect, g), -1);
	/* the callback's value stops it */
	make_dist(&w, 204, 9, 81);
	int calls = 0;
	assert_int_equal(rtw_split(&w.pk, stop_after_one, &calls), 7);
	assert_int_equal(calls, 1);
	free(g);
}

static void test_distances_reject(void **state)
{
	(void)state;
	static whole_dist w;

	make_dist(&w, 20, 1, 1);
	assert_int_equal(decode_pk(&w.pk), RTW_OK);
	/* boundaries that are fine: the last joint, the last anchor, d = 0,
	 * confidences 0 and 1, -0 */
	w.a[0] = RTW_MAX_JOINTS - 1;
	w.b[0] = RTW_ANCHOR_NODE + RTW_MAX_ANCHORS - 1;
	w.d[0] = 0;
	w.c[0] = 0;
	w.c[1] = 1;
	w.d[2] = -0.0f;
	assert_int_equal(decode_pk(&w.pk), RTW_OK);
	/* arrays of different lengths */
	w.df.n_node_b = 19;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);
	w.df.n_node_b = 20;
	w.df.n_distance = 19;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);
	w.df.n_distance = 20;
	w.df.n_confidence = 0;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);
	w.df.n_confidence = 20;
	/* ids: node_a past the joints or an anchor; node_b past the joints,
	 * between joints and anchors, past the anchors; a pair of one node */
	static const uint32_t bad_a[] = {RTW_MAX_JOINTS, RTW_ANCHOR_NODE, 0xffffffffu};
	for (size_t i = 0; i < sizeof bad_a / sizeof bad_a[0]; i++) {
		uint32_t keep = w.a[5];
		w.a[5] = bad_a[i];
		assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);
		w.a[5] = keep;
	}
	static const uint32_t bad_b[] = {RTW_MAX_JOINTS, RTW_ANCHOR_NODE - 1,
					 RTW_ANCHOR_NODE + RTW_MAX_ANCHORS, 0xffffffffu};
	for (size_t i = 0; i < sizeof bad_b / sizeof bad_b[0]; i++) {
		uint32_t keep = w.b[5];
		w.b[5] = bad_b[i];
		assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);
		w.b[5] = keep;
	}
	uint32_t keep = w.b[6];
	w.b[6] = w.a[6];
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);
	w.b[6] = keep;
	/* distances: NaN, Inf (nonfinite), negative (range) */
	w.d[7] = NAN;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_NONFINITE);
	w.d[7] = INFINITY;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_NONFINITE);
	w.d[7] = -0.001f;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);
	w.d[7] = 1;
	/* confidence: above 1, below 0, NaN */
	w.c[8] = 1.0001f;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);
	w.c[8] = -0.5f;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);
	w.c[8] = NAN;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_NONFINITE);
	w.c[8] = 0.5f;
	/* a range error wins over a NaN elsewhere, as for joints */
	w.d[9] = NAN;
	w.a[10] = RTW_MAX_JOINTS;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);
	w.d[9] = 1;
	w.a[10] = 3;
	assert_int_equal(decode_pk(&w.pk), RTW_OK);
	/* parts: 0 (unset), part == parts, past the limit */
	w.df.parts = 0;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);
	w.df.parts = 3;
	w.df.part = 3;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);
	w.df.part = 2;
	assert_int_equal(decode_pk(&w.pk), RTW_OK);
	w.df.parts = RTW_MAX_DIST_PARTS + 1;
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);
	w.df.parts = RTW_MAX_DIST_PARTS;
	w.df.part = RTW_MAX_DIST_PARTS - 1;
	assert_int_equal(decode_pk(&w.pk), RTW_OK);
	w.df.parts = 1;
	w.df.part = 0;
	/* the stream name */
	w.df.stream = "";
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);
	w.df.stream = "a\tb";
	assert_int_equal(decode_pk(&w.pk), RTW_REJ_RANGE);
	w.df.stream = stream63;
	/* a part of no pair is a frame in which nothing was measured */
	w.df.n_node_a = w.df.n_node_b = w.df.n_distance = w.df.n_confidence = 0;
	assert_int_equal(decode_pk(&w.pk), RTW_OK);
	/* more pairs than a datagram holds: size (caught before decoding) */
	static whole_dist big;
	make_dist(&big, 300, 1, 2);
	uint8_t buf[8192];
	size_t len = protobuf_c_message_get_packed_size(&big.pk.base);
	assert_true(len > RTW_MAX_DATAGRAM && len <= sizeof buf);
	protobuf_c_message_pack(&big.pk.base, buf);
	rtw_packet *out;
	assert_int_equal(rtw_decode(&arena, buf, len, &out), RTW_REJ_SIZE);
}

static float anchors_xyz[3 * (RTW_MAX_ANCHORS + 1)];

static void check_announce_anchors(const rtw_asm *a, const void *ctx)
{
	const whole *w = ctx;
	check_announce(a, ctx);
	assert_int_equal(a->nanchors, (int)w->an.n_anchors / 3);
	for (int k = 0; k < a->nanchors; k++)
		for (int i = 0; i < 3; i++)
			assert_true(a->anchors[k][i] == anchors_xyz[3 * k + i]);
}

static void test_announce_anchors(void **state)
{
	(void)state;
	dgrams *g = calloc(1, sizeof *g);
	for (int i = 0; i < 3 * (RTW_MAX_ANCHORS + 1); i++)
		anchors_xyz[i] = rndf();

	make_skel(&S, 4);
	whole_announce(&W, &S, 3);
	W.an.n_anchors = 3 * RTW_MAX_ANCHORS;
	W.an.anchors = anchors_xyz;
	assert_int_equal(decode_pk(&W.pk), RTW_OK);
	W.an.n_anchors = 3 * RTW_MAX_ANCHORS + 3; /* 17 */
	assert_int_equal(decode_pk(&W.pk), RTW_REJ_RANGE);
	W.an.n_anchors = 4; /* not x, y, z each */
	assert_int_equal(decode_pk(&W.pk), RTW_REJ_RANGE);
	W.an.n_anchors = 12;
	anchors_xyz[7] = NAN;
	assert_int_equal(decode_pk(&W.pk), RTW_REJ_NONFINITE);
	anchors_xyz[7] = 1.5f;

	/* split: the anchors go into every part, and reassembly keeps them */
	make_skel(&S, NJ);
	whole_announce(&W, &S, 0xabcdef);
	W.an.n_anchors = 12;
	W.an.anchors = anchors_xyz;
	split_into(&W.pk, g);
	assert_true(g->n > 1);
	for (int i = 0; i < g->n; i++)
		assert_int_equal(decode_ok(g->buf[i], g->len[i])->announce->n_anchors, 12);
	reassemble_every_order(g, NULL, check_announce_anchors, &W);
	/* none: nanchors 0 */
	W.an.n_anchors = 0;
	split_into(&W.pk, g);
	reassemble_every_order(g, NULL, check_announce_anchors, &W);
	free(g);
}

/* ---- no heap ------------------------------------------------------- */

#ifdef COUNT_ALLOCS
static int count_only(void *ctx, const uint8_t *d, size_t len)
{
	(void)d;
	(void)len;
	++*(int *)ctx;
	return 0;
}
#endif

/* Decoding (valid parts of every kind, garbage, truncations), splitting and
 * reassembling never touch the heap. */
static void test_no_heap(void **state)
{
	(void)state;
#ifndef COUNT_ALLOCS
	skip();
#else
	/* under valgrind (tests/valgrind-unit) its allocator replaces the
	 * ones that count here */
	if (getenv("RT_UNDER_VALGRIND"))
		skip();
	static skel s;
	static whole w;
	static rtw_asm a;
	dgrams *g = calloc(1, sizeof *g);
	rtw_packet *p;
	int n = 0;

	make_skel(&s, NJ);
	whole_announce(&w, &s, 3);
	assert_int_equal(rtw_split(&w.pk, collect, g), 0);
	whole_target(&w, &s);
	assert_int_equal(rtw_split(&w.pk, collect, g), 0);
	whole_frame(&w, &s, 3, 9);
	assert_int_equal(rtw_split(&w.pk, collect, g), 0);
	whole_pose(&w, &s, 3, 9, 3);
	assert_int_equal(rtw_split(&w.pk, collect, g), 0);
	static whole_dist wd;
	make_dist(&wd, 600, 3, 9);
	assert_int_equal(rtw_split(&wd.pk, collect, g), 0);

	long before = heap_allocs;
	assert_int_equal(rtw_split(&w.pk, count_only, &n), 0);
	assert_int_equal(rtw_split(&wd.pk, count_only, &n), 0);
	rtw_asm_reset(&a);
	for (int i = 0; i < g->n; i++) {
		assert_int_equal(rtw_decode(&arena, g->buf[i], g->len[i], &p), RTW_OK);
		rtw_asm_add(&a, p);
		for (size_t l = 1; l < g->len[i]; l += 97)
			rtw_decode(&arena, g->buf[i], l, &p);
	}
	uint8_t junk[RTW_MAX_DATAGRAM];
	for (int i = 0; i < 200; i++) {
		for (size_t k = 0; k < sizeof junk; k++)
			junk[k] = (uint8_t)rnd64();
		rtw_decode(&arena, junk, 1 + rndn(sizeof junk), &p);
	}
	long used = heap_allocs - before;
	assert_true(n > 0);
	if (used)
		fail_msg("%ld heap allocations while decoding, splitting, reassembling", used);
	/* and the count works: protobuf-c's default allocator is counted */
	before = heap_allocs;
	p = retargetd__v1__packet__unpack(NULL, g->len[0], g->buf[0]);
	assert_non_null(p);
	assert_true(heap_allocs > before);
	retargetd__v1__packet__free_unpacked(p, NULL);
	free(g);
#endif
}

/* ---- fuzz ----------------------------------------------------------- */

static void fuzz_one(rtw_asm *as, const uint8_t *d, size_t len, long *ok)
{
	rtw_packet *p;
	if (rtw_decode(&arena, d, len, &p) != RTW_OK) {
		assert_null(p);
		return;
	}
	(*ok)++;
	/* whatever decodes must be usable: re-encode it, reassemble it */
	uint8_t out[4 * RTW_MAX_DATAGRAM];
	assert_true(rtw_encode(p, out, sizeof out) > 0);
	switch (p->body_case) {
	case RETARGETD__V1__PACKET__BODY_ANNOUNCE:
	case RETARGETD__V1__PACKET__BODY_TARGET:
	case RETARGETD__V1__PACKET__BODY_FRAME:
	case RETARGETD__V1__PACKET__BODY_POSE: {
		rtw_asm_result r = rtw_asm_add(as, p);
		assert_true(r >= RTW_ASM_PARTIAL && r <= RTW_ASM_INVALID);
		if (r == RTW_ASM_MISMATCH)
			rtw_asm_reset(as);
		break;
	}
	default: break;
	}
}

static void test_fuzz(void **state)
{
	(void)state;
	static rtw_asm as;
	static skel s;
	static whole w;
	dgrams *seeds = calloc(1, sizeof *seeds);
	uint8_t buf[RTW_MAX_DATAGRAM + 8];
	long iters = 200000, ok = 0;
	const char *e = getenv("RTW_FUZZ_ITERS");

	if (e)
		iters = atol(e);
	if ((e = getenv("RTW_FUZZ_SEED")))
		rng = strtoull(e, NULL, 0);

	/* seeds: parts of every splittable kind, and small packets */
	make_skel(&s, NJ);
	whole_announce(&w, &s, 3);
	assert_int_equal(rtw_split(&w.pk, collect, seeds), 0);
	whole_frame(&w, &s, 3, 9);
	assert_int_equal(rtw_split(&w.pk, collect, seeds), 0);
	whole_pose(&w, &s, 3, 9, 3);
	assert_int_equal(rtw_split(&w.pk, collect, seeds), 0);
	whole_target(&w, &s);
	assert_int_equal(rtw_split(&w.pk, collect, seeds), 0);
	make_skel(&s, 2);
	whole_pose(&w, &s, 3, 9, 1);
	assert_int_equal(rtw_split(&w.pk, collect, seeds), 0);
	static whole_dist wd;
	make_dist(&wd, 204, 3, 9);
	assert_int_equal(rtw_split(&wd.pk, collect, seeds), 0);
	static float anc[12] = {1, 2, 3, -4, 5, 6, 7, -8, 9, 10, 11, -12};
	make_skel(&s, 3);
	whole_announce(&w, &s, 3);
	w.an.n_anchors = 12;
	w.an.anchors = anc;
	assert_int_equal(rtw_split(&w.pk, collect, seeds), 0);

	rtw_asm_reset(&as);
	for (long it = 0; it < iters; it++) {
		size_t len;
		unsigned mode = rndn(8);
		if (mode == 0) {
			/* random bytes */
			len = rndn(RTW_MAX_DATAGRAM + 2);
			for (size_t i = 0; i < len; i++)
				buf[i] = (uint8_t)rnd64();
		} else {
			int k = (int)rndn((unsigned)seeds->n);
			len = seeds->len[k];
			memcpy(buf, seeds->buf[k], len);
			int nmut = 1 + (int)rndn(4);
			for (int m = 0; m < nmut; m++) {
				size_t at = len ? rndn((unsigned)len) : 0;
				switch (rndn(6)) {
				case 0: /* flip a bit */
					if (len)
						buf[at] ^= (uint8_t)(1u << rndn(8));
					break;
				case 1: /* a random byte */
					if (len)
						buf[at] = (uint8_t)rnd64();
					break;
				case 2: /* an interesting byte */
					if (len) {
						static const uint8_t v[] = {0, 0x7f, 0x80, 0xff, 0x01, 0x3a, 0x0a};
						buf[at] = v[rndn(sizeof v)];
					}
					break;
				case 3: /* truncate */
					len = at;
					break;
				case 4: /* insert a byte */
					if (len < RTW_MAX_DATAGRAM + 1) {
						memmove(buf + at + 1, buf + at, len - at);
						buf[at] = (uint8_t)rnd64();
						len++;
					}
					break;
				case 5: /* delete a byte */
					if (len) {
						memmove(buf + at, buf + at + 1, len - at - 1);
						len--;
					}
					break;
				}
			}
		}
		fuzz_one(&as, buf, len, &ok);
	}
	/* mutants often stay valid: make sure the loop exercised both */
	if (iters >= 1000)
		assert_true(ok > 0 && ok < iters);
	print_message("fuzz: %ld datagrams, %ld decoded\n", iters, ok);
	free(seeds);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_hash_vectors),
		cmocka_unit_test(test_round_trip_small),
		cmocka_unit_test(test_split_sizes),
		cmocka_unit_test(test_reassemble_announce),
		cmocka_unit_test(test_reassemble_target),
		cmocka_unit_test(test_reassemble_frame),
		cmocka_unit_test(test_reassemble_pose),
		cmocka_unit_test(test_asm_replace_and_mismatch),
		cmocka_unit_test(test_reject_bytes),
		cmocka_unit_test(test_reject_fields),
	    cmocka_unit_test(test_distances_split),
	    cmocka_unit_test(test_distances_reject),
	    cmocka_unit_test(test_announce_anchors),
		cmocka_unit_test(test_no_heap),
		cmocka_unit_test(test_fuzz),
	};

	return cmocka_run_group_tests(tests, NULL, NULL);
}
