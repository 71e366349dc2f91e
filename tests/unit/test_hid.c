/* Unit tests for the HID sensor report format (proto/rt_hid.c): the report
 * descriptor byte by byte and walked as HID items, pack/parse round trips of
 * every report, every rejection rule (length, ID, count, node ids, flags,
 * padding, identification fields), and a fuzz loop: random and mutated
 * reports never crash the parser, and whatever parses packs back to the
 * same bytes (the encoding is canonical).
 *
 * RT_HID_FUZZ_ITERS in the environment changes the fuzz loop's length.
 */
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <setjmp.h>
#include <cmocka.h>

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "rt_hid.h"

static const uint8_t expect_desc[RT_HID_DESCRIPTOR_LEN] = {
    0x06, 0x52, 0xFF, 0x09, 0x01, 0xA1, 0x01, 0x15, 0x00, 0x26, 0xFF, 0x00, 0x75, 0x08,
    0x95, 0x3F, 0x85, 0x01, 0x09, 0x10, 0x81, 0x02, 0x85, 0x02, 0x09, 0x11, 0x81, 0x02,
    0x85, 0x03, 0x09, 0x12, 0xB1, 0x02, 0x85, 0x04, 0x09, 0x13, 0xB1, 0x02, 0xC0,
};

static void test_descriptor_bytes(void **state)
{
	(void)state;
	assert_memory_equal(rt_hid_descriptor_suit, expect_desc, RT_HID_DESCRIPTOR_LEN);
	uint8_t t[RT_HID_DESCRIPTOR_LEN];
	memcpy(t, expect_desc, sizeof t);
	t[4] = RT_HID_USAGE_TRACKER;
	assert_memory_equal(rt_hid_descriptor_tracker, t, RT_HID_DESCRIPTOR_LEN);
}

/* Walk the descriptor as HID 1.11 short items, as a host's parser would:
 * every report is 8 bits x 63 after its ID, logical range 0..255 (item
 * data is signed: 255 needs two bytes), inputs 1 and 2, features 3 and 4,
 * one application collection on page 0xFF52. */
static void test_descriptor_items(void **state)
{
	(void)state;
	const uint8_t *d = rt_hid_descriptor_suit;
	int i = 0, depth = 0, maxdepth = 0;
	long lmin = -1, lmax = -1, rsize = -1, rcount = -1, rid = -1, page = -1;
	int inputs[8] = {0}, features[8] = {0};
	while (i < RT_HID_DESCRIPTOR_LEN) {
		uint8_t pfx = d[i];
		int size = (pfx & 3) == 3 ? 4 : pfx & 3;
		assert_true(i + 1 + size <= RT_HID_DESCRIPTOR_LEN);
		long v = 0;
		for (int k = 0; k < size; k++)
			v |= (long)d[i + 1 + k] << (8 * k);
		long sv = v; /* signed, as Logical Minimum / Maximum are read */
		if (size && (v >> (8 * size - 1) & 1))
			sv = v - (1L << (8 * size));
		switch (pfx & 0xFC) {
		case 0x04: page = v; break;
		case 0x14: lmin = sv; break;
		case 0x24: lmax = sv; break;
		case 0x74: rsize = v; break;
		case 0x94: rcount = v; break;
		case 0x84: rid = v; break;
		case 0x08: break; /* usage */
		case 0xA0:
			depth++;
			maxdepth = depth > maxdepth ? depth : maxdepth;
			assert_int_equal(v, 1); /* application */
			break;
		case 0xC0: depth--; break;
		case 0x80:
		case 0xB0:
			assert_int_equal(page, RT_HID_USAGE_PAGE);
			assert_int_equal(lmin, 0);
			assert_int_equal(lmax, 255);
			assert_int_equal(rsize * rcount, 8 * (RT_HID_REPORT_LEN - 1));
			assert_true(rid >= 1 && rid < 8);
			assert_int_equal(v, 0x02); /* Data,Var,Abs */
			if ((pfx & 0xFC) == 0x80)
				inputs[rid]++;
			else
				features[rid]++;
			break;
		default: fail_msg("unexpected item 0x%02x at %d", pfx, i);
		}
		i += 1 + size;
	}
	assert_int_equal(i, RT_HID_DESCRIPTOR_LEN);
	assert_int_equal(depth, 0);
	assert_int_equal(maxdepth, 1);
	assert_int_equal(inputs[RT_HID_ID_DIST], 1);
	assert_int_equal(inputs[RT_HID_ID_POS], 1);
	assert_int_equal(features[RT_HID_ID_IDENT], 1);
	assert_int_equal(features[RT_HID_ID_CONFIG], 1);
	assert_int_equal(inputs[3] + inputs[4] + features[1] + features[2], 0);
}

static rt_hid_input dist_report(void)
{
	rt_hid_input in;
	memset(&in, 0, sizeof in);
	in.id = RT_HID_ID_DIST;
	in.seq = 0xBEEF;
	in.time_us = 0x89ABCDEFu;
	in.flags = RT_HID_FLAG_LAST;
	in.n = 3;
	in.dist[0] = (rt_hid_dist){.a = 0, .b = 1, .mm = 431, .conf = 255};
	in.dist[1] = (rt_hid_dist){.a = 63, .b = 5, .mm = 65535, .conf = 1};
	in.dist[2] = (rt_hid_dist){.a = 2, .b = RT_HID_ANCHOR_BASE + 15, .mm = 3000, .conf = 0};
	return in;
}

static rt_hid_input pos_report(void)
{
	rt_hid_input in;
	memset(&in, 0, sizeof in);
	in.id = RT_HID_ID_POS;
	in.seq = 7;
	in.time_us = 123456;
	in.n = 2;
	in.pos[0] = (rt_hid_pos){.node = 0, .x = -32768, .y = 900, .z = 32767};
	in.pos[1] = (rt_hid_pos){.node = 63, .x = 1, .y = -2, .z = 3};
	return in;
}

static void test_dist_roundtrip(void **state)
{
	(void)state;
	rt_hid_input in = dist_report(), out;
	uint8_t b[RT_HID_REPORT_LEN];
	char why[200];
	assert_int_equal(rt_hid_pack_input(&in, b, why, sizeof why), RT_HID_REPORT_LEN);
	/* the layout of HID.md, byte by byte */
	static const uint8_t head[] = {0x01, 0xEF, 0xBE, 0xEF, 0xCD, 0xAB, 0x89, 0x01,
	                               0x03, 0x00, 0x01, 0xAF, 0x01, 0xFF, 0x3F, 0x05,
	                               0xFF, 0xFF, 0x01, 0x02, 0x8F, 0xB8, 0x0B, 0x00};
	assert_memory_equal(b, head, sizeof head);
	for (size_t i = sizeof head; i < sizeof b; i++)
		assert_int_equal(b[i], 0);
	memset(&out, 0x55, sizeof out);
	assert_int_equal(rt_hid_parse_input(b, sizeof b, &out, why, sizeof why), RT_HID_OK);
	assert_int_equal(out.id, RT_HID_ID_DIST);
	assert_int_equal(out.seq, 0xBEEF);
	assert_int_equal(out.time_us, 0x89ABCDEFu);
	assert_int_equal(out.flags, RT_HID_FLAG_LAST);
	assert_int_equal(out.n, 3);
	for (int k = 0; k < 3; k++) {
		assert_int_equal(out.dist[k].a, in.dist[k].a);
		assert_int_equal(out.dist[k].b, in.dist[k].b);
		assert_int_equal(out.dist[k].mm, in.dist[k].mm);
		assert_int_equal(out.dist[k].conf, in.dist[k].conf);
	}
	/* an empty report (no measurement this time) is valid */
	in.n = 0;
	assert_int_equal(rt_hid_pack_input(&in, b, NULL, 0), RT_HID_REPORT_LEN);
	assert_int_equal(rt_hid_parse_input(b, sizeof b, &out, NULL, 0), RT_HID_OK);
	assert_int_equal(out.n, 0);
	/* all 11 slots */
	in.n = RT_HID_DIST_SLOTS;
	for (int k = 0; k < in.n; k++)
		in.dist[k] =
		    (rt_hid_dist){.a = (uint8_t)k, .b = (uint8_t)(k + 1), .mm = 100, .conf = 9};
	assert_int_equal(rt_hid_pack_input(&in, b, NULL, 0), RT_HID_REPORT_LEN);
	assert_int_equal(rt_hid_parse_input(b, sizeof b, &out, NULL, 0), RT_HID_OK);
	assert_int_equal(out.n, RT_HID_DIST_SLOTS);
	assert_int_equal(out.dist[10].b, 11);
}

static void test_pos_roundtrip(void **state)
{
	(void)state;
	rt_hid_input in = pos_report(), out;
	uint8_t b[RT_HID_REPORT_LEN];
	assert_int_equal(rt_hid_pack_input(&in, b, NULL, 0), RT_HID_REPORT_LEN);
	static const uint8_t head[] = {0x02, 0x07, 0x00, 0x40, 0xE2, 0x01, 0x00, 0x00,
	                               0x02, 0x00, 0x00, 0x80, 0x84, 0x03, 0xFF, 0x7F,
	                               0x3F, 0x01, 0x00, 0xFE, 0xFF, 0x03, 0x00};
	assert_memory_equal(b, head, sizeof head);
	assert_int_equal(rt_hid_parse_input(b, sizeof b, &out, NULL, 0), RT_HID_OK);
	assert_int_equal(out.id, RT_HID_ID_POS);
	assert_int_equal(out.n, 2);
	assert_int_equal(out.flags, 0);
	assert_int_equal(out.pos[0].x, -32768);
	assert_int_equal(out.pos[0].y, 900);
	assert_int_equal(out.pos[0].z, 32767);
	assert_int_equal(out.pos[1].node, 63);
	assert_int_equal(out.pos[1].y, -2);
	in.n = RT_HID_POS_SLOTS;
	for (int k = 0; k < in.n; k++)
		in.pos[k] = (rt_hid_pos){.node = (uint8_t)(10 + k), .x = (int16_t)k};
	assert_int_equal(rt_hid_pack_input(&in, b, NULL, 0), RT_HID_REPORT_LEN);
	assert_int_equal(rt_hid_parse_input(b, sizeof b, &out, NULL, 0), RT_HID_OK);
	assert_int_equal(out.n, 7);
}

/* parse b (len bytes) expecting status st, and `why` mentioning what. */
static void expect(const uint8_t *b, size_t len, int st, const char *what)
{
	char why[256] = "";
	rt_hid_input out;
	int rc = rt_hid_parse_input(b, len, &out, why, sizeof why);
	if (rc != st)
		fail_msg("want %s, got %s (%s)", rt_hid_status_name(st), rt_hid_status_name(rc),
		         why);
	if (what && !strstr(why, what))
		fail_msg("'%s' does not mention '%s'", why, what);
}

static void test_input_rejects(void **state)
{
	(void)state;
	uint8_t big[300], b[RT_HID_REPORT_LEN];
	rt_hid_input in = dist_report();
	assert_int_equal(rt_hid_pack_input(&in, b, NULL, 0), RT_HID_REPORT_LEN);
	memset(big, 0, sizeof big);
	memcpy(big, b, sizeof b);

	/* length: exactly 64 */
	expect(NULL, 64, RT_HID_SHORT, "short");
	expect(b, 0, RT_HID_SHORT, "0 bytes");
	expect(b, 1, RT_HID_SHORT, NULL);
	expect(b, 63, RT_HID_SHORT, "63 bytes");
	expect(big, 65, RT_HID_OVERSIZED, "65 bytes");
	expect(big, sizeof big, RT_HID_OVERSIZED, "oversized");

	/* report ID */
	static const uint8_t ids[] = {0x00, 0x03, 0x04, 0x05, 0x80, 0xFF};
	for (size_t i = 0; i < sizeof ids; i++) {
		uint8_t t[RT_HID_REPORT_LEN];
		memcpy(t, b, sizeof t);
		t[0] = ids[i];
		expect(t, sizeof t, RT_HID_BAD_ID, "report ID");
	}

	uint8_t t[RT_HID_REPORT_LEN];
#define MUT(off, val, st, what)                                                                    \
	do {                                                                                       \
		memcpy(t, b, sizeof t);                                                            \
		t[off] = (uint8_t)(val);                                                           \
		expect(t, sizeof t, st, what);                                                     \
	} while (0)
	MUT(7, 0x02, RT_HID_BAD_FLAGS, "flags");
	MUT(7, 0x81, RT_HID_BAD_FLAGS, "reserved");
	MUT(8, 12, RT_HID_BAD_COUNT, "count 12");
	MUT(8, 255, RT_HID_BAD_COUNT, "11 slots");
	MUT(9, 64, RT_HID_BAD_NODE, "node_a 0x40");              /* slot 0 a */
	MUT(9, 0x80, RT_HID_BAD_NODE, "anchors only as node_b"); /* anchor as a */
	MUT(10, 64, RT_HID_BAD_NODE, "node_b 0x40");             /* slot 0 b */
	MUT(10, 0x90, RT_HID_BAD_NODE, "node_b 0x90");           /* anchor 16 */
	MUT(10, 0x7F, RT_HID_BAD_NODE, NULL);
	MUT(10, 0, RT_HID_BAD_NODE, "both 0");        /* a == b */
	MUT(9 + 3 * 5, 1, RT_HID_NONZERO, "byte 24"); /* first unused slot */
	MUT(63, 1, RT_HID_NONZERO, "byte 63");        /* last byte */
	MUT(8, 2, RT_HID_NONZERO, "byte 19");         /* count lowered: slot 2 left */
	/* a valid report with count 4 whose slot 3 is garbage */
	MUT(8, 4, RT_HID_BAD_NODE, "slot 3");

	/* positions */
	in = pos_report();
	assert_int_equal(rt_hid_pack_input(&in, b, NULL, 0), RT_HID_REPORT_LEN);
	MUT(8, 8, RT_HID_BAD_COUNT, "count 8");
	MUT(9, 64, RT_HID_BAD_NODE, "node 0x40");
	MUT(16, 0, RT_HID_BAD_NODE, "twice");
	MUT(7, 0x04, RT_HID_BAD_FLAGS, NULL);
	MUT(9 + 2 * 7, 1, RT_HID_NONZERO, "unused slot");
	MUT(58, 1, RT_HID_NONZERO, "reserved");
	MUT(63, 0xFF, RT_HID_NONZERO, "byte 63");
#undef MUT
}

static void test_pack_rejects(void **state)
{
	(void)state;
	uint8_t b[RT_HID_REPORT_LEN];
	char why[200];
	rt_hid_input in = dist_report();
	in.n = 12;
	assert_int_equal(rt_hid_pack_input(&in, b, why, sizeof why), RT_HID_BAD_COUNT);
	in = dist_report();
	in.dist[1].b = in.dist[1].a;
	assert_int_equal(rt_hid_pack_input(&in, b, why, sizeof why), RT_HID_BAD_NODE);
	in = dist_report();
	in.flags = 0x10;
	assert_int_equal(rt_hid_pack_input(&in, b, why, sizeof why), RT_HID_BAD_FLAGS);
	in.id = RT_HID_ID_IDENT;
	assert_int_equal(rt_hid_pack_input(&in, b, why, sizeof why), RT_HID_BAD_ID);
	in = pos_report();
	in.pos[1].node = in.pos[0].node;
	assert_int_equal(rt_hid_pack_input(&in, b, why, sizeof why), RT_HID_BAD_NODE);
	in.n = -1;
	assert_int_equal(rt_hid_pack_input(&in, b, why, sizeof why), RT_HID_BAD_COUNT);
	assert_int_equal(rt_hid_pack_input(NULL, b, why, sizeof why), RT_HID_INVALID);
}

static void test_ident(void **state)
{
	(void)state;
	rt_hid_ident id = {
	    .version = 1, .kind = RT_HID_KIND_SUIT, .nodes = 17, .anchors = 4, .max_rate_hz = 240};
	snprintf(id.model, sizeof id.model, "retargetd test suit v1");
	uint8_t b[RT_HID_REPORT_LEN];
	char why[200];
	assert_int_equal(rt_hid_pack_ident(&id, b, why, sizeof why), RT_HID_REPORT_LEN);
	static const uint8_t head[] = {0x03, 0x01, 0x01, 0x11, 0x04, 0xF0, 0x00, 0x00, 'r'};
	assert_memory_equal(b, head, sizeof head);
	rt_hid_ident out;
	assert_int_equal(rt_hid_parse_ident(b, sizeof b, &out, why, sizeof why), RT_HID_OK);
	assert_int_equal(out.nodes, 17);
	assert_int_equal(out.anchors, 4);
	assert_int_equal(out.max_rate_hz, 240);
	assert_string_equal(out.model, "retargetd test suit v1");

	/* a full 32-byte model name, no NUL inside the report */
	memset(id.model, 'M', RT_HID_MODEL_LEN);
	id.model[RT_HID_MODEL_LEN] = 0;
	assert_int_equal(rt_hid_pack_ident(&id, b, NULL, 0), RT_HID_REPORT_LEN);
	assert_int_equal(rt_hid_parse_ident(b, sizeof b, &out, NULL, 0), RT_HID_OK);
	assert_int_equal(strlen(out.model), RT_HID_MODEL_LEN);

	snprintf(id.model, sizeof id.model, "ok");
	assert_int_equal(rt_hid_pack_ident(&id, b, NULL, 0), RT_HID_REPORT_LEN);
	uint8_t t[RT_HID_REPORT_LEN];
#define MUT(off, val, st)                                                                          \
	do {                                                                                       \
		memcpy(t, b, sizeof t);                                                            \
		t[off] = (uint8_t)(val);                                                           \
		assert_int_equal(rt_hid_parse_ident(t, sizeof t, &out, why, sizeof why), st);      \
	} while (0)
	MUT(0, 0x01, RT_HID_BAD_ID);
	MUT(1, 0, RT_HID_BAD_FIELD);    /* version 0 */
	MUT(2, 3, RT_HID_BAD_FIELD);    /* kind */
	MUT(3, 65, RT_HID_BAD_FIELD);   /* nodes */
	MUT(4, 17, RT_HID_BAD_FIELD);   /* anchors */
	MUT(7, 1, RT_HID_NONZERO);      /* reserved */
	MUT(8, 0x07, RT_HID_BAD_FIELD); /* control character in the name */
	MUT(11, 'x', RT_HID_NONZERO);   /* not NUL-padded after "ok" */
	MUT(40, 1, RT_HID_NONZERO);
	MUT(63, 1, RT_HID_NONZERO);
	/* a later protocol version may use the reserved bytes */
	memcpy(t, b, sizeof t);
	t[1] = 2;
	t[7] = 9;
	t[50] = 1;
	assert_int_equal(rt_hid_parse_ident(t, sizeof t, &out, NULL, 0), RT_HID_OK);
	assert_int_equal(out.version, 2);
#undef MUT
	assert_int_equal(rt_hid_parse_ident(b, 63, &out, NULL, 0), RT_HID_SHORT);
	assert_int_equal(rt_hid_parse_ident(b, 65, &out, NULL, 0), RT_HID_OVERSIZED);
	id.kind = 0;
	assert_int_equal(rt_hid_pack_ident(&id, b, NULL, 0), RT_HID_BAD_FIELD);
	id.kind = 2;
	id.model[0] = '\n';
	assert_int_equal(rt_hid_pack_ident(&id, b, NULL, 0), RT_HID_INVALID);
}

static void test_config(void **state)
{
	(void)state;
	rt_hid_config c = {.rate_hz = 1000, .streaming = 1}, out;
	uint8_t b[RT_HID_REPORT_LEN];
	assert_int_equal(rt_hid_pack_config(&c, b, NULL, 0), RT_HID_REPORT_LEN);
	static const uint8_t head[] = {0x04, 0xE8, 0x03, 0x01, 0x00};
	assert_memory_equal(b, head, sizeof head);
	assert_int_equal(rt_hid_parse_config(b, sizeof b, &out, NULL, 0), RT_HID_OK);
	assert_int_equal(out.rate_hz, 1000);
	assert_int_equal(out.streaming, 1);
	b[3] = 3;
	assert_int_equal(rt_hid_parse_config(b, sizeof b, &out, NULL, 0), RT_HID_BAD_FLAGS);
	b[3] = 0;
	b[4] = 1;
	assert_int_equal(rt_hid_parse_config(b, sizeof b, &out, NULL, 0), RT_HID_NONZERO);
	b[4] = 0;
	b[0] = 3;
	assert_int_equal(rt_hid_parse_config(b, sizeof b, &out, NULL, 0), RT_HID_BAD_ID);
	c.streaming = 2;
	assert_int_equal(rt_hid_pack_config(&c, b, NULL, 0), RT_HID_INVALID);
}

static void test_status_names(void **state)
{
	(void)state;
	assert_string_equal(rt_hid_status_name(RT_HID_OK), "ok");
	assert_string_equal(rt_hid_status_name(RT_HID_SHORT), "short");
	assert_string_equal(rt_hid_status_name(RT_HID_OVERSIZED), "oversized");
	assert_string_equal(rt_hid_status_name(RT_HID_NONZERO), "padding");
	assert_string_equal(rt_hid_status_name(RT_HID_INVALID), "invalid");
	assert_string_equal(rt_hid_status_name(-RT_HID_STATUS_COUNT), "unknown");
	assert_string_equal(rt_hid_status_name(1), "unknown");
}

static uint64_t rng = 0x9E3779B97F4A7C15ull;
static uint64_t next(void)
{
	rng ^= rng << 13;
	rng ^= rng >> 7;
	rng ^= rng << 17;
	return rng;
}

/* Random and mutated reports: never a crash or an out-of-bounds read
 * (ASan), and whatever parses is canonical: it packs back to the bytes. */
static void test_fuzz(void **state)
{
	(void)state;
	long iters = 200000;
	const char *e = getenv("RT_HID_FUZZ_ITERS");
	if (e)
		iters = atol(e);
	rt_hid_input good[2] = {dist_report(), pos_report()};
	uint8_t valid[2][RT_HID_REPORT_LEN];
	for (int k = 0; k < 2; k++)
		assert_int_equal(rt_hid_pack_input(&good[k], valid[k], NULL, 0), RT_HID_REPORT_LEN);
	long ok = 0;
	for (long it = 0; it < iters; it++) {
		size_t len = RT_HID_REPORT_LEN;
		uint64_t r = next();
		if (r % 16 == 0)
			len = (size_t)(next() % 130);
		uint8_t *b = malloc(len ? len : 1); /* exact size: ASan sees any overread */
		assert_non_null(b);
		if (r % 3 == 0) {
			for (size_t i = 0; i < len; i++)
				b[i] = (uint8_t)next();
			if (len)
				b[0] = (uint8_t)(1 + next() % 2);
		} else {
			for (size_t i = 0; i < len; i++)
				b[i] = i < RT_HID_REPORT_LEN ? valid[r & 1][i] : 0;
			int nm = 1 + (int)(next() % 3);
			for (int m = 0; m < nm && len; m++)
				b[next() % len] = (uint8_t)next();
		}
		char why[256];
		rt_hid_input in;
		int rc = rt_hid_parse_input(b, len, &in, why, sizeof why);
		if (rc == RT_HID_OK) {
			uint8_t back[RT_HID_REPORT_LEN];
			assert_int_equal(len, RT_HID_REPORT_LEN);
			assert_int_equal(rt_hid_pack_input(&in, back, NULL, 0), RT_HID_REPORT_LEN);
			assert_memory_equal(back, b, RT_HID_REPORT_LEN);
			ok++;
		} else {
			assert_true(rc < 0 && rc > -RT_HID_STATUS_COUNT);
			assert_true(strlen(why) > 0);
		}
		rt_hid_ident id;
		rc = rt_hid_parse_ident(b, len, &id, why, sizeof why);
		if (rc == RT_HID_OK)
			assert_true(strlen(id.model) <= RT_HID_MODEL_LEN);
		rt_hid_config c;
		(void)rt_hid_parse_config(b, len, &c, why, sizeof why);
		free(b);
	}
	/* the mutations keep some reports valid */
	if (iters >= 10000)
		assert_true(ok > iters / 50);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
	    cmocka_unit_test(test_descriptor_bytes),
	    cmocka_unit_test(test_descriptor_items),
	    cmocka_unit_test(test_dist_roundtrip),
	    cmocka_unit_test(test_pos_roundtrip),
	    cmocka_unit_test(test_input_rejects),
	    cmocka_unit_test(test_pack_rejects),
	    cmocka_unit_test(test_ident),
	    cmocka_unit_test(test_config),
	    cmocka_unit_test(test_status_names),
	    cmocka_unit_test(test_fuzz),
	};
	return cmocka_run_group_tests(tests, NULL, NULL);
}
