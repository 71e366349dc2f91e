/* Unit tests for what the BVH reader accepts and the writer writes
 * (daemon/core/rt_bvh.c; issue 19): whatever one accepts the other
 * handles, writing what was read and reading it again gives the same
 * bytes, and a file can only make the reader allocate in proportion to
 * what it contains.
 *
 * Linked with -Wl,--wrap=malloc (bvh.cmake) so the largest single request
 * libretarget makes while parsing is measured, not guessed.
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

/* ---- the largest malloc request ---------------------------------------- */

void *__real_malloc(size_t n);
void *__wrap_malloc(size_t n);
static size_t largest_request;

void *__wrap_malloc(size_t n)
{
	if (n > largest_request)
		largest_request = n;
	return __real_malloc(n);
}

/* ---- helpers ----------------------------------------------------------- */

#define H_TOP                                                                                      \
	"HIERARCHY\n"                                                                              \
	"ROOT Hips\n"                                                                              \
	"{\n"                                                                                      \
	"\tOFFSET 0 0 0\n"                                                                         \
	"\tCHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation\n"
#define H_CHEST                                                                                    \
	"\tJOINT Chest\n"                                                                          \
	"\t{\n"                                                                                    \
	"\t\tOFFSET 0 1 0\n"                                                                       \
	"\t\tCHANNELS 3 Zrotation Xrotation Yrotation\n"                                           \
	"\t\tEnd Site\n"                                                                           \
	"\t\t{\n"                                                                                  \
	"\t\t\tOFFSET 0 1 0\n"                                                                     \
	"\t\t}\n"                                                                                  \
	"\t}\n"
#define HIER H_TOP H_CHEST "}\n" /* lines 1-15 */
#define FT(t) "MOTION\nFrames: 1\nFrame Time: " t "\n" /* lines 16-18 */
#define ROW "1 2 3 4 5 6 7 8 9\n"

static int parse(const char *text, rt_bvh *b, rt_err *err)
{
	return rt_bvh_parse("t.bvh", text, strlen(text), 1, b, err);
}

static void parse_ok(const char *text, size_t len, rt_bvh *b)
{
	rt_err err = {""};
	int rc = rt_bvh_parse("ok.bvh", text, len, 1, b, &err);

	if (rc)
		print_error("%s\n", err.msg);
	assert_int_equal(rc, 0);
}

static void parse_bad(const char *text, const char *key1, const char *key2)
{
	rt_bvh b;
	rt_err err = {""};

	assert_int_equal(parse(text, &b, &err), RT_ERR_PARSE);
	if (!strstr(err.msg, key1) || (key2 && !strstr(err.msg, key2)))
		fail_msg("message '%s' lacks '%s' / '%s'", err.msg, key1, key2 ? key2 : "");
	assert_null(b.motion);
}

static char *write_mem(const rt_bvh *b, size_t *len)
{
	char *buf = NULL;
	FILE *f = open_memstream(&buf, len);

	assert_non_null(f);
	assert_int_equal(rt_bvh_write(f, &b->skel, b->motion, b->nframes, b->frame_time), 0);
	assert_int_equal(fclose(f), 0);
	return buf;
}

/* read -> write -> read -> write: the two written texts are the same
 * bytes, the frame time survives exactly and every value within the
 * writer's 5e-7 (plus a double's spacing at 1e9, 1.2e-7). */
static void round_trip_text(const char *text, size_t len)
{
	rt_bvh a, b, c;
	size_t l1, l2;

	parse_ok(text, len, &a);
	char *t1 = write_mem(&a, &l1);
	parse_ok(t1, l1, &b);
	char *t2 = write_mem(&b, &l2);
	assert_int_equal(l1, l2);
	assert_memory_equal(t1, t2, l1);
	parse_ok(t2, l2, &c);
	assert_true(a.frame_time == b.frame_time);
	assert_int_equal(a.nframes, b.nframes);
	for (size_t v = 0; v < (size_t)a.nframes * (size_t)a.skel.nchannels; v++)
		if (!(fabs(a.motion[v] - b.motion[v]) <= 6.2e-7))
			fail_msg("value %zu: %.17g became %.17g", v, a.motion[v], b.motion[v]);
	rt_bvh_free(&a);
	rt_bvh_free(&b);
	rt_bvh_free(&c);
	free(t1);
	free(t2);
}

static void round_trip_str(const char *text)
{
	round_trip_text(text, strlen(text));
}

/* ---- Frame Time ---------------------------------------------------------- */

static void test_frame_time_range(void **state)
{
	(void)state;
	/* below the range: was accepted, written "0.0000000", then refused */
	parse_bad(HIER FT("4e-8") ROW, "t.bvh:18:", "out of range");
	parse_bad(HIER FT("0.00000099") ROW, "t.bvh:18:", "1e-06 to 3600");
	parse_bad(HIER FT("3600.5") ROW, "t.bvh:18:", "out of range");
	parse_bad(HIER FT("0") ROW, "t.bvh:18:", "positive");
	/* the ends of the range and typical rates read, write and read back
	 * exactly */
	round_trip_str(HIER FT("0.000001") ROW);
	round_trip_str(HIER FT("3600") ROW);
	round_trip_str(HIER FT("0.0083333") ROW);
	round_trip_str(HIER FT("0.008333333333333333") ROW);
	round_trip_str(HIER FT("1.2345678901234567e-05") ROW);

	/* what is written: the shortest text that reads back exactly */
	rt_bvh b;
	size_t len;
	parse_ok(HIER FT("0.0083333") ROW, strlen(HIER FT("0.0083333") ROW), &b);
	b.frame_time = 1.0 / 120;
	char *t = write_mem(&b, &len);
	assert_non_null(strstr(t, "\nFrame Time: 0.008333333333333333\n"));
	free(t);
	b.frame_time = 0.0083333;
	t = write_mem(&b, &len);
	assert_non_null(strstr(t, "\nFrame Time: 0.0083333\n"));
	free(t);

	/* the writer refuses what the reader would refuse, naming it */
	FILE *f = tmpfile();
	rt_err err = {""};
	assert_non_null(f);
	assert_int_equal(rt_bvh_write(f, &b.skel, b.motion, 1, 4e-8), RT_ERR_INVALID);
	assert_int_equal(rt_bvh_write_check(&b.skel, b.motion, 1, 4e-8, &err), RT_ERR_INVALID);
	assert_non_null(strstr(err.msg, "Frame Time 4e-08 is out of range"));
	assert_int_equal(rt_bvh_write(f, &b.skel, b.motion, 1, 3601), RT_ERR_INVALID);
	assert_int_equal(ftell(f), 0);
	fclose(f);
	rt_bvh_free(&b);
}

/* ---- magnitudes ---------------------------------------------------------- */

static void test_magnitudes(void **state)
{
	(void)state;
	/* above ~1e121 %.6f wrote more characters than the reader takes
	 * ("number too long"); now the reader refuses beyond 1e9 */
	parse_bad(HIER FT("0.01") "1 2 3 4 5 6 7 8 1e122\n", "t.bvh:19:", "out of range");
	parse_bad(HIER FT("0.01") "1 2 3 4 5 6 7 8 -1000000000.5\n", "t.bvh:19:", "RT_BVH_MAX_ABS");
	parse_bad(H_TOP "\tJOINT Chest\n\t{\n\t\tOFFSET 0 1e10 0\n", "t.bvh:8:", "OFFSET");
	/* the limits themselves, the smallest magnitudes and -0 round-trip */
	round_trip_str(HIER FT("0.01") "1e9 -1e9 999999999.999999 -999999999.123457 1e-300 "
				       "-0 4.9e-324 0.0000005 123.4567891234\n");
	round_trip_str(H_TOP "\tJOINT Chest\n\t{\n\t\tOFFSET -1e9 1e9 0.5e-6\n"
			     "\t\tCHANNELS 3 Zrotation Xrotation Yrotation\n"
			     "\t\tEnd Site\n\t\t{\n\t\t\tOFFSET 1e9 0 -1e9\n\t\t}\n\t}\n}\n" FT("0.01") ROW);

	/* the writer: out of range and non-finite values are refused with the
	 * frame, joint and channel named, nothing written */
	static const char good[] = HIER "MOTION\nFrames: 2\nFrame Time: 0.01\n" ROW ROW;
	rt_bvh b;
	rt_err err = {""};
	parse_ok(good, sizeof good - 1, &b);
	b.motion[9 + 7] = 1e10; /* frame 1, Chest, its 2nd channel: Xrotation */
	assert_int_equal(rt_bvh_write_check(&b.skel, b.motion, 2, 0.01, &err), RT_ERR_INVALID);
	if (!strstr(err.msg, "frame 1, joint 'Chest', Xrotation: 1e+10 is beyond"))
		fail_msg("message: %s", err.msg);
	b.motion[9 + 7] = NAN;
	assert_int_equal(rt_bvh_write_check(&b.skel, b.motion, 2, 0.01, &err), RT_ERR_INVALID);
	assert_non_null(strstr(err.msg, "not finite"));
	b.motion[9 + 7] = 8;
	b.skel.joints[1].offset[0] = -2e9;
	assert_int_equal(rt_bvh_write_check(&b.skel, b.motion, 2, 0.01, &err), RT_ERR_INVALID);
	assert_non_null(strstr(err.msg, "'Chest': OFFSET"));
	b.skel.joints[1].offset[0] = 0;
	assert_int_equal(rt_bvh_write_check(&b.skel, b.motion, 2, 0.01, &err), 0);
	rt_bvh_free(&b);
}

/* ---- names the reader would read differently ------------------------------ */

static void test_write_names(void **state)
{
	static const char good[] = HIER FT("0.01") ROW;
	static const char *const refused[] = {"a  b", " a", "a ", "a {", "{", "a\tb", ""};
	rt_bvh b;
	rt_err err = {""};

	(void)state;
	parse_ok(good, sizeof good - 1, &b);
	for (size_t i = 0; i < sizeof refused / sizeof refused[0]; i++) {
		snprintf(b.skel.joints[1].name, RT_NAME_LEN, "%s", refused[i]);
		if (rt_bvh_write_check(&b.skel, b.motion, 1, 0.01, &err) != RT_ERR_INVALID)
			fail_msg("name '%s' was accepted", refused[i]);
		assert_non_null(strstr(err.msg, "joint 1: name"));
	}
	snprintf(b.skel.joints[1].name, RT_NAME_LEN, "Hips");
	assert_int_equal(rt_bvh_write_check(&b.skel, b.motion, 1, 0.01, &err), RT_ERR_INVALID);
	assert_non_null(strstr(err.msg, "duplicate joint name 'Hips'"));
	/* the reader refuses such a name too (found by fuzz_bvh: "ROOT HI\t{\t{"
	 * was read as "HI {", which the writer cannot write) */
	parse_bad("HIERARCHY\nROOT HI\t{\t\t\t{\n\tOFFSET 81 194002 0.\n}\nMOTION\nFrames: 0\n"
		  "Frame Time: 1\n", "t.bvh:2:", "joint name 'HI {' ends in '{'");
	parse_bad("HIERARCHY\nROOT { {\n OFFSET 0 0 0\n}\n", "t.bvh:2:", "ends in '{'");
	/* these read back as written */
	static const char *const kept[] = {"a { b", "{a", "a{", "Left Up Leg", "}"};
	for (size_t i = 0; i < sizeof kept / sizeof kept[0]; i++) {
		rt_bvh c;
		size_t len;
		snprintf(b.skel.joints[1].name, RT_NAME_LEN, "%s", kept[i]);
		char *t = write_mem(&b, &len);
		parse_ok(t, len, &c);
		assert_string_equal(c.skel.joints[1].name, kept[i]);
		rt_bvh_free(&c);
		free(t);
	}
	rt_bvh_free(&b);
}

/* ---- real data: written bytes are stable ---------------------------------- */

static void test_round_trip_fixtures(void **state)
{
	static const char *const files[] = {
		RT_TEST_DATA "/cmu-mb_13_29-short.bvh",
		RT_TEST_DATA "/cmu-3dsmax_131_01-short.bvh",
		RT_TEST_DATA "/cmu-daz-scaled_60_01-short.bvh",
	};

	(void)state;
	for (size_t i = 0; i < sizeof files / sizeof files[0]; i++) {
		FILE *f = fopen(files[i], "rb");
		assert_non_null(f);
		char *text = malloc(1 << 22);
		assert_non_null(text);
		size_t n = fread(text, 1, 1 << 22, f);
		fclose(f);
		round_trip_text(text, n);
		free(text);
	}
}

/* ---- memory before validation ---------------------------------------------- */

/* 128 joints x 6 channels, "Frames: 1200000", then 1,200,000 lines of one
 * value each (2.4 MB): the line count agrees with Frames, so the reader used
 * to allocate 1200000 x 768 doubles (7.4 GB) before finding that line 1 has
 * 1 value, not 768. */
static void test_allocation_bounded(void **state)
{
	size_t cap = 64 << 20, n = 0;
	char *text = malloc(cap);
	rt_bvh b;
	rt_err err = {""};

	(void)state;
	assert_non_null(text);
	n += (size_t)sprintf(text + n, "HIERARCHY\nROOT j0\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition "
				       "Yposition Zposition Xrotation Yrotation Zrotation\n");
	for (int j = 1; j < 128; j++)
		n += (size_t)sprintf(text + n, " JOINT j%d\n {\n OFFSET 0 1 0\n CHANNELS 6 Xposition "
					       "Yposition Zposition Xrotation Yrotation Zrotation\n }\n",
				     j);
	n += (size_t)sprintf(text + n, "}\nMOTION\nFrames: 1200000\nFrame Time: 0.01\n");
	size_t motion_at = n;
	for (int f = 0; f < 1200000; f++) {
		text[n++] = '0';
		text[n++] = '\n';
	}
	assert_true(n - motion_at == 2400000);

	largest_request = 0;
	assert_int_equal(rt_bvh_parse("big.bvh", text, n, 1, &b, &err), RT_ERR_PARSE);
	if (!strstr(err.msg, "frame 0: expected 768 values, found 1"))
		fail_msg("message: %s", err.msg);
	/* (2.4 MB + 1) / 2 values at most: 9.6 MB; measured: 9600000 bytes */
	print_message("largest allocation: %zu bytes\n", largest_request);
	assert_true(largest_request <= 8 * ((n - motion_at + 64) / 2));
	assert_true(largest_request >= 1000000); /* the bound, not something else */

	/* the same file made valid (768 values a line, 10 frames) still gets
	 * its full array */
	n = motion_at - strlen("1200000\nFrame Time: 0.01\n") - strlen("Frames: ");
	n += (size_t)sprintf(text + n, "Frames: 10\nFrame Time: 0.01\n");
	for (int f = 0; f < 10; f++) {
		for (int c = 0; c < 768; c++)
			n += (size_t)sprintf(text + n, c ? " %d" : "%d", c);
		text[n++] = '\n';
	}
	parse_ok(text, n, &b);
	assert_int_equal(b.nframes, 10);
	assert_true(b.motion[9 * 768 + 767] == 767);
	rt_bvh_free(&b);
	free(text);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_frame_time_range),
		cmocka_unit_test(test_magnitudes),
		cmocka_unit_test(test_write_names),
		cmocka_unit_test(test_round_trip_fixtures),
		cmocka_unit_test(test_allocation_bounded),
	};
	return cmocka_run_group_tests(tests, NULL, NULL);
}
