/* The wire-format pre-scan in front of protobuf-c (proto/rt_wire.c
 * rtw_prescan; issue 19, PROTOCOL.md "Validation").
 *
 * Two findings of a fuzz run against a protobuf-c 1.4.1 built with UBSan:
 * parse_tag_and_wiretype shifts the 5th byte of a tag varint as an int past
 * bit 31 (signed overflow), and parse_packed_repeated_member copies 0 bytes
 * to a NULL array for an empty packed field. Debian's libprotobuf-c is not
 * built with UBSan, so our ASan+UBSan build cannot see either inside it;
 * what is tested here is that those exact bytes never reach protobuf-c:
 * rtw_decode refuses them as RTW_REJ_WIRE ("wire"), while every datagram
 * our encoder produces, and what other conforming encoders produce (unknown
 * fields of later versions up to 4-byte tags, non-minimal varints), still
 * decodes.
 */
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <setjmp.h>
#include <cmocka.h>

#include <stdio.h>
#include <string.h>

#include "rt_wire.h"

static rtw_arena arena;

static rtw_reject decode(const uint8_t *b, size_t n)
{
	rtw_packet *p;
	rtw_reject r = rtw_decode(&arena, b, n, &p);
	assert_true((r == RTW_OK) == (p != NULL));
	return r;
}

#define DEC(bytes) decode((const uint8_t *)(bytes), sizeof(bytes) - 1)
#define SCAN(bytes) rtw_prescan((const uint8_t *)(bytes), sizeof(bytes) - 1)

/* A Packet { version: 1, announce_request { stream: "s" } }: 08 01 62 03 0a 01 73 */
#define VERSION "\x08\x01"
#define AREQ "\x62\x03\x0a\x01\x73"

static void test_five_byte_tags(void **state)
{
	(void)state;
	/* the reference is good */
	assert_int_equal(DEC(VERSION AREQ), RTW_OK);
	/* a 5-byte tag whose 5th byte is >= 0x40 (0x7f << 25 overflows an
	 * int) at the top level: an unknown field, varint 0 */
	assert_int_equal(SCAN(VERSION AREQ "\xf8\xff\xff\xff\x7f\x00"), RTW_REJ_WIRE);
	assert_int_equal(DEC(VERSION AREQ "\xf8\xff\xff\xff\x7f\x00"), RTW_REJ_WIRE);
	/* any 5-byte tag, even one with a small 5th byte or a non-minimal
	 * encoding of field 1 */
	assert_int_equal(DEC(VERSION AREQ "\x80\x80\x80\x80\x01\x00"), RTW_REJ_WIRE);
	assert_int_equal(DEC("\x88\x80\x80\x80\x00\x01" AREQ), RTW_REJ_WIRE);
	/* inside a nested message (protobuf-c parses AnnounceRequest's tags
	 * with the same function) */
	assert_int_equal(DEC(VERSION "\x62\x09\x0a\x01\x73\xf8\xff\xff\xff\x7f\x00"), RTW_REJ_WIRE);
	/* and two deep: Packet > Announce > Joint */
	assert_int_equal(DEC(VERSION "\x52\x0a\x3a\x08\x0a\x01\x61\xf8\xff\xff\xff\x7f\x00"),
			 RTW_REJ_WIRE);
	/* a tag cut short is not protobuf: malformed, as protobuf-c says */
	assert_int_equal(DEC(VERSION AREQ "\xf8\xff\xff"), RTW_REJ_MALFORMED);
	assert_int_equal(DEC(VERSION AREQ "\xf8\xff\xff\xff"), RTW_REJ_MALFORMED);

	/* what stays accepted: unknown fields with tags of up to 4 bytes
	 * (field numbers below 2^25) of every wire type, and a non-minimal
	 * 4-byte tag of a known field */
	assert_int_equal(DEC(VERSION AREQ "\xf8\xff\xff\x7f\x05"), RTW_OK);	   /* varint */
	assert_int_equal(DEC(VERSION AREQ "\xf9\xff\x7f" "12345678"), RTW_OK);   /* 64-bit */
	assert_int_equal(DEC(VERSION AREQ "\xfa\x7f\x02\x00\x00"), RTW_OK);       /* bytes */
	assert_int_equal(DEC(VERSION AREQ "\xfd\xff\xff\x7f" "1234"), RTW_OK);   /* 32-bit */
	assert_int_equal(DEC(VERSION AREQ "\xfa\x7f\x00"), RTW_OK); /* an empty unknown field */
	assert_int_equal(DEC("\x88\x80\x80\x00\x01" AREQ), RTW_OK);
}

static void test_empty_packed(void **state)
{
	(void)state;
	/* Packet { version: 1, frame { stream: "s", njoints: 1,
	 * positions: 3 floats } } is good ... */
	assert_int_equal(DEC(VERSION "\x5a\x13\x0a\x01\x73\x28\x01\x3a\x0c"
				     "\x00\x00\x80\x3f\x00\x00\x80\x3f\x00\x00\x80\x3f"),
			 RTW_OK);
	/* ... an empty packed positions field (3a 00) is refused before
	 * protobuf-c would memcpy 0 bytes to NULL */
	assert_int_equal(SCAN(VERSION "\x5a\x07\x0a\x01\x73\x28\x01\x3a\x00"), RTW_REJ_WIRE);
	assert_int_equal(DEC(VERSION "\x5a\x07\x0a\x01\x73\x28\x01\x3a\x00"), RTW_REJ_WIRE);
	/* also next to a non-empty one of the same field */
	assert_int_equal(DEC(VERSION "\x5a\x15\x0a\x01\x73\x28\x01\x3a\x00\x3a\x0c"
				     "\x00\x00\x80\x3f\x00\x00\x80\x3f\x00\x00\x80\x3f"),
			 RTW_REJ_WIRE);
	/* every packed field of the schema: DistanceFrame node_a (8, varint
	 * elements), distance (10, floats); Pose rotations (13); Announce
	 * anchors (12); TargetSkeleton end_offsets (12), has_end (11, bools) */
	assert_int_equal(DEC(VERSION "\x9a\x01\x02\x42\x00"), RTW_REJ_WIRE);
	assert_int_equal(DEC(VERSION "\x9a\x01\x02\x52\x00"), RTW_REJ_WIRE);
	assert_int_equal(DEC(VERSION "\x8a\x01\x02\x6a\x00"), RTW_REJ_WIRE);
	assert_int_equal(DEC(VERSION "\x52\x02\x62\x00"), RTW_REJ_WIRE);
	assert_int_equal(DEC(VERSION "\x82\x01\x02\x62\x00"), RTW_REJ_WIRE);
	assert_int_equal(DEC(VERSION "\x82\x01\x02\x5a\x00"), RTW_REJ_WIRE);
	/* an empty string or bytes field is fine (not packed): Subscribe
	 * padding (5) empty, then padded to 64 bytes by an unknown field */
	{
		uint8_t b[80] = "\x08\x01\x6a\x43\x2a\x00\xfa\x7f\x3e";
		size_t n = 9 + 62;
		assert_int_equal(decode(b, n), RTW_OK);
	}
}

static void test_not_protobuf(void **state)
{
	(void)state;
	/* field 0, groups, wire types 6 and 7, a length past the end, a
	 * varint of 11 bytes: malformed (protobuf-c refuses all of them) */
	assert_int_equal(DEC("\x00\x01"), RTW_REJ_MALFORMED);
	assert_int_equal(DEC(VERSION "\x0b\x0c"), RTW_REJ_MALFORMED);
	assert_int_equal(DEC(VERSION "\x0e"), RTW_REJ_MALFORMED);
	assert_int_equal(DEC(VERSION "\x0f"), RTW_REJ_MALFORMED);
	assert_int_equal(DEC(VERSION "\x62\x7f\x0a"), RTW_REJ_MALFORMED);
	assert_int_equal(DEC("\x08\xff\xff\xff\xff\xff\xff\xff\xff\xff\xff\x01"), RTW_REJ_MALFORMED);
	assert_string_equal(rtw_reject_name(RTW_REJ_WIRE), "wire");
}

/* Every kind our encoder writes passes the pre-scan (the daemon's and the
 * client's datagrams are all built by rtw_encode). */
static int scan_ok(void *ctx, const uint8_t *d, size_t n)
{
	(*(int *)ctx)++;
	assert_int_equal(rtw_prescan(d, n), RTW_OK);
	assert_int_equal(decode(d, n), RTW_OK);
	return 0;
}

static void test_encoder_output(void **state)
{
	static Retargetd__V1__Joint j[3];
	static Retargetd__V1__Joint *jp[3] = {&j[0], &j[1], &j[2]};
	static const char *names[3] = {"Hips", "Spine", "Head"};
	static int parents[3] = {-1, 0, 1};
	static float off[3][3] = {{0, 0, 0}, {0, 1, 0}, {0, 1, 0}};
	static float pos[9] = {1, 2, 3, 4, 5, 6, 7, 8, 9}, rot[12] = {1, 0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0};
	static float anchors[3] = {1, 2, 3};
	static uint32_t na[2] = {0, 1}, nb[2] = {1, 1000};
	static float dist[2] = {1, 2}, conf[2] = {1, 0.5f};
	rtw_packet p;
	int n = 0;

	(void)state;
	for (int i = 0; i < 3; i++) {
		retargetd__v1__joint__init(&j[i]);
		j[i].name = (char *)names[i];
		j[i].parent = parents[i];
		j[i].oy = off[i][1];
	}
	uint32_t h = rtw_skeleton_hash(3, names, parents, (const float(*)[3])off);

	Retargetd__V1__Announce an = RETARGETD__V1__ANNOUNCE__INIT;
	an.stream = "s";
	an.n_joints = 3;
	an.joints = jp;
	an.skeleton_hash = h;
	an.n_anchors = 3;
	an.anchors = anchors;
	rtw_packet_init(&p);
	p.body_case = RETARGETD__V1__PACKET__BODY_ANNOUNCE;
	p.announce = &an;
	assert_int_equal(rtw_split(&p, scan_ok, &n), 0);

	Retargetd__V1__Frame fr = RETARGETD__V1__FRAME__INIT;
	fr.stream = "s";
	fr.n_positions = 9;
	fr.positions = pos;
	fr.skeleton_hash = h;
	rtw_packet_init(&p);
	p.body_case = RETARGETD__V1__PACKET__BODY_FRAME;
	p.frame = &fr;
	assert_int_equal(rtw_split(&p, scan_ok, &n), 0);

	Retargetd__V1__Pose po = RETARGETD__V1__POSE__INIT;
	Retargetd__V1__SolverFigures sf = RETARGETD__V1__SOLVER_FIGURES__INIT;
	po.stream = "s";
	po.n_rotations = 12;
	po.rotations = rot;
	po.n_positions = 9;
	po.positions = pos;
	po.solver = &sf;
	sf.iterations = 3;
	rtw_packet_init(&p);
	p.body_case = RETARGETD__V1__PACKET__BODY_POSE;
	p.pose = &po;
	assert_int_equal(rtw_split(&p, scan_ok, &n), 0);

	Retargetd__V1__DistanceFrame df = RETARGETD__V1__DISTANCE_FRAME__INIT;
	df.stream = "s";
	df.n_node_a = df.n_node_b = df.n_distance = df.n_confidence = 2;
	df.node_a = na;
	df.node_b = nb;
	df.distance = dist;
	df.confidence = conf;
	rtw_packet_init(&p);
	p.body_case = RETARGETD__V1__PACKET__BODY_DISTANCES;
	p.distances = &df;
	assert_int_equal(rtw_split(&p, scan_ok, &n), 0);
	/* a distance frame with no pair: no packed field is written at all */
	df.n_node_a = df.n_node_b = df.n_distance = df.n_confidence = 0;
	assert_int_equal(rtw_split(&p, scan_ok, &n), 0);
	assert_int_equal(n, 5);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_five_byte_tags),
		cmocka_unit_test(test_empty_packed),
		cmocka_unit_test(test_not_protobuf),
		cmocka_unit_test(test_encoder_output),
	};
	return cmocka_run_group_tests(tests, NULL, NULL);
}
