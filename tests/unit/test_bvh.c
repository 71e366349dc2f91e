/* Unit tests for the BVH reader and writer (daemon/core/rt_bvh.c).
 *
 * Real data: the trimmed CMU fixtures in RT_TEST_DATA always, and every
 * *.bvh in RT_SHARED_MOCAP when that folder exists (skipped otherwise; the
 * Bandai files live only there). Bad input: small BVH strings, each also
 * run with CRLF and lone-CR line ends to check that line numbers do not
 * change.
 */
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <setjmp.h>
#include <cmocka.h>

#include <dirent.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "rt_bvh.h"

#define FIX_MB RT_TEST_DATA "/cmu-mb_13_29-short.bvh"
#define FIX_MAX RT_TEST_DATA "/cmu-3dsmax_131_01-short.bvh"
#define FIX_DAZ RT_TEST_DATA "/cmu-daz-scaled_60_01-short.bvh"

static const char *const fixtures[] = { FIX_MB, FIX_MAX, FIX_DAZ };

#define NFIX (sizeof fixtures / sizeof fixtures[0])

/* ---- helpers --------------------------------------------------------- */

static rt_bvh *load(const char *path)
{
	rt_bvh *b = calloc(1, sizeof *b);
	rt_err err = { "" };
	int rc;

	assert_non_null(b);
	rc = rt_bvh_load(path, b, &err);
	if (rc)
		print_error("%s\n", err.msg);
	assert_int_equal(rc, 0);
	return b;
}

static void unload(rt_bvh *b)
{
	rt_bvh_free(b);
	free(b);
}

static char *slurp(const char *path, size_t *len)
{
	FILE *f = fopen(path, "rb");
	char *p;
	long n;

	assert_non_null(f);
	assert_int_equal(fseek(f, 0, SEEK_END), 0);
	n = ftell(f);
	assert_true(n >= 0);
	rewind(f);
	p = malloc((size_t)n + 1);
	assert_non_null(p);
	assert_int_equal(fread(p, 1, (size_t)n, f), (size_t)n);
	fclose(f);
	p[n] = 0;
	*len = (size_t)n;
	return p;
}

static int shared_present(void)
{
	DIR *d = opendir(RT_SHARED_MOCAP);

	if (!d)
		return 0;
	closedir(d);
	return 1;
}

static int ends_with(const char *s, const char *suffix)
{
	size_t n = strlen(s), m = strlen(suffix);

	return n >= m && strcmp(s + n - m, suffix) == 0;
}

static int count_ends(const rt_skeleton *s)
{
	int i, n = 0;

	for (i = 0; i < s->njoints; i++)
		n += s->joints[i].has_end;
	return n;
}

/* Relative 1e-6 with an absolute floor of 1e-6 (%.6f output). */
static void assert_close(double a, double b)
{
	double tol = 1e-6 * fmax(1.0, fabs(a));

	if (!(fabs(a - b) <= tol)) {
		print_error("%.9g != %.9g\n", a, b);
		fail();
	}
}

static void assert_same_skeleton(const rt_skeleton *a, const rt_skeleton *b)
{
	int i, k;

	assert_int_equal(a->njoints, b->njoints);
	assert_int_equal(a->nchannels, b->nchannels);
	for (i = 0; i < a->njoints; i++) {
		const rt_joint *x = &a->joints[i], *y = &b->joints[i];
		assert_string_equal(x->name, y->name);
		assert_int_equal(x->parent, y->parent);
		assert_int_equal(x->nchan, y->nchan);
		assert_int_equal(x->chan_base, y->chan_base);
		assert_int_equal(x->has_end, y->has_end);
		for (k = 0; k < x->nchan; k++)
			assert_int_equal(x->chan[k], y->chan[k]);
		for (k = 0; k < 3; k++) {
			assert_close(x->offset[k], y->offset[k]);
			if (x->has_end)
				assert_close(x->end_offset[k], y->end_offset[k]);
		}
	}
}

/* Structural checks every successfully parsed file must pass. */
static void check_sane(const rt_bvh *b)
{
	const rt_skeleton *s = &b->skel;
	int i, base = 0;

	assert_true(s->njoints >= 1 && s->njoints <= RT_MAX_JOINTS);
	assert_int_equal(s->joints[0].parent, -1);
	for (i = 0; i < s->njoints; i++) {
		if (i > 0)
			assert_true(s->joints[i].parent >= 0 && s->joints[i].parent < i);
		assert_int_equal(s->joints[i].chan_base, base);
		base += s->joints[i].nchan;
	}
	assert_int_equal(s->nchannels, base);
	assert_true(b->frame_time > 0);
	assert_true(b->nframes > 0);
	assert_non_null(b->motion);
	for (size_t v = 0; v < (size_t)b->nframes * (size_t)s->nchannels; v++)
		assert_true(isfinite(b->motion[v]));
}

static void check_layout(const rt_joint *j, const char *layout)
{
	static const char *const names[6] = { "Xp", "Yp", "Zp", "Xr", "Yr", "Zr" };
	char got[32] = "";
	int k;

	for (k = 0; k < j->nchan; k++) {
		strcat(got, names[j->chan[k]]);
		if (k + 1 < j->nchan)
			strcat(got, " ");
	}
	if (strcmp(got, layout) != 0) {
		print_error("%s: layout '%s', expected '%s'\n", j->name, got, layout);
		fail();
	}
}

/* Family checks by file name prefix (the held-out set uses the same four
 * families under the same prefixes). */
static void check_family(const char *file, const rt_bvh *b)
{
	const rt_skeleton *s = &b->skel;
	int i;

	if (strncmp(file, "cmu-mb_", 7) == 0 || strncmp(file, "cmu-3dsmax_", 11) == 0) {
		assert_int_equal(s->njoints, 31);
		assert_int_equal(s->nchannels, 96);
		assert_int_equal(count_ends(s), 7);
		assert_string_equal(s->joints[0].name, "Hips");
		check_layout(&s->joints[0], "Xp Yp Zp Zr Yr Xr");
		for (i = 1; i < s->njoints; i++)
			assert_int_equal(s->joints[i].nchan, 3);
		if (file[4] == 'm') {
			check_layout(&s->joints[1], "Zr Yr Xr");
			assert_true(rt_skel_find(s, "LeftForeArm") > 0);
		} else {
			/* mixed rotation orders: legs ZYX, arms ZXY */
			check_layout(&s->joints[rt_skel_find(s, "LeftKnee")], "Zr Yr Xr");
			check_layout(&s->joints[rt_skel_find(s, "LeftElbow")], "Zr Xr Yr");
		}
	} else if (strncmp(file, "cmu-daz", 7) == 0) {
		assert_int_equal(s->njoints, 43);
		assert_int_equal(s->nchannels, 132);
		assert_int_equal(count_ends(s), 14);
		assert_string_equal(s->joints[0].name, "hip");
		check_layout(&s->joints[0], "Xp Yp Zp Zr Yr Xr");
		for (i = 1; i < s->njoints; i++)
			check_layout(&s->joints[i], "Zr Xr Yr");
	} else if (strncmp(file, "dataset-", 8) == 0) {
		assert_int_equal(s->njoints, 22);
		assert_int_equal(s->nchannels, 132);
		assert_int_equal(count_ends(s), 5);
		assert_string_equal(s->joints[0].name, "joint_Root");
		for (i = 0; i < s->njoints; i++)
			check_layout(&s->joints[i], "Xp Yp Zp Zr Xr Yr");
		/* (The mocap README says all five End Sites are at 0 0 0; that
		 * is not true of dataset-1_bow_normal_001, so not checked.) */
	}
}

/* Known facts about the developer-visible files (README table). */
static const struct known {
	const char *file;
	int frames;
	double frame_time;
	int idx0, idx1; /* two value indexes in frame 0 ... */
	double v0, v1;	/* ... and their values */
} known[] = {
	{ "cmu-mb_13_29.bvh", 4593, 0.0083333, 0, 1, -0.0035, 15.8971 },
	{ "cmu-3dsmax_131_01.bvh", 994, 0.0083333, 0, 1, 5.2300, 16.9002 },
	{ "cmu-3dsmax_131_03.bvh", 1102, 0.0083333, 0, 1, 5.1723, 16.9371 },
	{ "cmu-daz-scaled_60_01.bvh", 2242, 0.008333, 0, 131, -0.537652, 0.151702 },
	{ "dataset-1_dance-short_normal_001.bvh", 1901, 0.0333333, 13, 14, 5.1072e-06,
	  -5.51765e-07 },
	{ "dataset-1_walk_normal_001.bvh", 195, 0.0333333, 13, 14, 5.1072e-06, -5.51764e-07 },
	{ "dataset-2_run_normal_040.bvh", 114, 0.0333333, 0, 131, 0, -25.3639 },
	{ "dataset-1_kick_normal_001.bvh", 358, 0.0333333, 13, 131, 5.1072e-06, -16.7759 },
	{ "dataset-1_punch_normal_001.bvh", 224, 0.0333333, 13, 131, 5.1072e-06, -22.8224 },
	{ "dataset-1_bow_normal_001.bvh", 138, 0.0333333, 6, 13, 0.0408292, 5.1072e-06 },
	{ "dataset-1_slash_normal_001.bvh", 402, 0.0333333, 13, 131, 5.1072e-06, -16.5719 },
};

static void check_known(const char *file, const rt_bvh *b)
{
	size_t i;

	for (i = 0; i < sizeof known / sizeof known[0]; i++) {
		const struct known *k = &known[i];
		if (strcmp(k->file, file) != 0)
			continue;
		assert_int_equal(b->nframes, k->frames);
		assert_true(b->frame_time == k->frame_time);
		/* parsed exactly as strtod would: same double */
		assert_true(b->motion[k->idx0] == k->v0);
		assert_true(b->motion[k->idx1] == k->v1);
	}
}

/* ---- real files ------------------------------------------------------ */

static void test_shared_files(void **state)
{
	struct dirent *de;
	DIR *d;
	int n = 0;

	(void)state;
	if (!shared_present())
		skip();
	d = opendir(RT_SHARED_MOCAP);
	assert_non_null(d);
	while ((de = readdir(d))) {
		char path[4096];
		rt_skeleton *sk;
		rt_bvh *b;
		rt_err err;

		if (!ends_with(de->d_name, ".bvh"))
			continue;
		snprintf(path, sizeof path, "%s/%s", RT_SHARED_MOCAP, de->d_name);
		b = load(path);
		check_sane(b);
		check_family(de->d_name, b);
		check_known(de->d_name, b);

		/* The skeleton-only reader sees the same hierarchy. */
		sk = calloc(1, sizeof *sk);
		assert_non_null(sk);
		assert_int_equal(rt_bvh_load_skeleton(path, sk, &err), 0);
		assert_same_skeleton(sk, &b->skel);
		free(sk);
		unload(b);
		n++;
	}
	closedir(d);
	assert_true(n > 0);
}

static void test_fixtures(void **state)
{
	static const char *const base[NFIX] = {
		"cmu-mb_13_29.bvh",
		"cmu-3dsmax_131_01.bvh",
		"cmu-daz-scaled_60_01.bvh",
	};
	size_t i;

	(void)state;
	for (i = 0; i < NFIX; i++) {
		rt_bvh *b = load(fixtures[i]);
		check_sane(b);
		check_family(base[i], b);
		assert_int_equal(b->nframes, 241);
		assert_true(b->frame_time == (i == 2 ? 0.008333 : 0.0083333));
		unload(b);
	}
}

/* The fixtures are the first 241 frames of the shared files, value for
 * value. */
static void test_fixtures_match_originals(void **state)
{
	static const char *const orig[NFIX] = {
		RT_SHARED_MOCAP "/cmu-mb_13_29.bvh",
		RT_SHARED_MOCAP "/cmu-3dsmax_131_01.bvh",
		RT_SHARED_MOCAP "/cmu-daz-scaled_60_01.bvh",
	};
	size_t i;

	(void)state;
	if (access(orig[0], R_OK) != 0)
		skip();
	for (i = 0; i < NFIX; i++) {
		rt_bvh *a = load(fixtures[i]), *b = load(orig[i]);
		assert_same_skeleton(&a->skel, &b->skel);
		assert_memory_equal(a->motion, b->motion,
				    sizeof(double) * 241 * (size_t)a->skel.nchannels);
		unload(a);
		unload(b);
	}
}

static void test_fixture_values(void **state)
{
	rt_bvh *b;
	int nc;

	(void)state;
	b = load(FIX_MB);
	nc = b->skel.nchannels;
	assert_true(b->motion[0] == -0.0035);
	assert_true(b->motion[1] == 15.8971);
	assert_true(b->skel.joints[2].offset[0] == 1.57338); /* LeftUpLeg */
	assert_true(b->motion[240 * nc + nc - 1] == -2.5646);
	unload(b);

	b = load(FIX_MAX);
	assert_true(b->motion[0] == 5.2300);
	assert_true(b->skel.joints[2].offset[1] == -1.64261); /* LeftHip */
	unload(b);

	b = load(FIX_DAZ);
	nc = b->skel.nchannels;
	assert_true(b->motion[0] == -0.537652);
	assert_true(b->skel.joints[1].offset[1] == 0.161626); /* abdomen */
	assert_true(b->motion[240 * nc + nc - 1] == 3.723060);
	unload(b);
}

/* Line numbers in a real file with mixed CRLF/LF: break one value on a
 * given line and look for that line in the message. */
static void test_fixture_line_numbers(void **state)
{
	static const int targets[] = { 2, 5, 186, 189, 300, 428 };
	size_t len, i, t;
	char *text = slurp(FIX_MAX, &len);

	(void)state;
	for (t = 0; t < sizeof targets / sizeof targets[0]; t++) {
		int line = 1;
		char *copy = malloc(len), want[64];
		rt_bvh b;
		rt_err err;
		size_t at = len;

		assert_non_null(copy);
		memcpy(copy, text, len);
		/* independent line counter: LF, CRLF and CR each end a line */
		for (i = 0; i < len && line < targets[t]; i++) {
			if (copy[i] == '\r' && i + 1 < len && copy[i + 1] == '\n')
				i++;
			if (copy[i] == '\r' || copy[i] == '\n')
				line++;
		}
		/* first non-space byte on the target line becomes '#' */
		for (; i < len; i++) {
			if (copy[i] != ' ' && copy[i] != '\t') {
				at = i;
				break;
			}
		}
		assert_true(at < len);
		copy[at] = '#';
		assert_int_equal(rt_bvh_parse("x.bvh", copy, len, 1, &b, &err), RT_ERR_PARSE);
		snprintf(want, sizeof want, "x.bvh:%d: ", targets[t]);
		if (strncmp(err.msg, want, strlen(want)) != 0) {
			print_error("line %d: got '%s'\n", targets[t], err.msg);
			fail();
		}
		free(copy);
	}
	free(text);
}

/* ---- bad input ------------------------------------------------------- */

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
#define MOT(n) "MOTION\nFrames: " #n "\nFrame Time: 0.0333333\n" /* lines 16-18 */
#define ROW "1 2 3 4 5 6 7 8 9\n"
#define GOOD HIER MOT(2) ROW ROW

static const struct bad {
	const char *text;
	int need_motion;
	int code;
	int line;
	const char *key1, *key2;
} bad[] = {
	/* numbers */
	{ HIER MOT(2) ROW "1 2 3 nan 5 6 7 8 9\n", 1, RT_ERR_PARSE, 20, "'nan'", "bad number" },
	{ HIER MOT(2) "1 2 3 4 5 6 7 8 inf\n" ROW, 1, RT_ERR_PARSE, 19, "'inf'", NULL },
	{ HIER MOT(2) "1 2 3 4 5 6 7 8 -Infinity\n" ROW, 1, RT_ERR_PARSE, 19, "'-Infinity'", NULL },
	{ HIER MOT(2) "0x1A 2 3 4 5 6 7 8 9\n" ROW, 1, RT_ERR_PARSE, 19, "'0x1A'", NULL },
	{ HIER MOT(2) ROW "1 2 3 4 5 6 7 8 1.2.3\n", 1, RT_ERR_PARSE, 20, "'1.2.3'", NULL },
	{ HIER MOT(2) ROW "1 2 3 4 5 6 7 8 1e\n", 1, RT_ERR_PARSE, 20, "'1e'", NULL },
	{ HIER MOT(2) ROW "1 2 3 4 5 6 7 8 --1\n", 1, RT_ERR_PARSE, 20, "'--1'", NULL },
	{ HIER MOT(2) ROW "1 2 3 4 5 6 7 8 1,5\n", 1, RT_ERR_PARSE, 20, "'1,5'", NULL },
	{ HIER MOT(2) ROW "1 2 3 4 5 6 7 8 .\n", 1, RT_ERR_PARSE, 20, "'.'", NULL },
	{ HIER MOT(2) ROW "1 2 3 4 5 6 7 8 e5\n", 1, RT_ERR_PARSE, 20, "'e5'", NULL },
	{ HIER MOT(2) ROW "1 2 3 4 5 6 7 8 1e999\n", 1, RT_ERR_PARSE, 20, "'1e999'", "range" },
	{ HIER MOT(2) ROW "1 2 3 4 5 6 7 8 9\x01\n", 1, RT_ERR_PARSE, 20, "\\x01", NULL },
	{ H_TOP "\tJOINT Chest\n\t{\n\t\tOFFSET 0 nan 0\n", 1, RT_ERR_PARSE, 8, "'nan'", "OFFSET" },
	/* motion line counts */
	{ HIER MOT(2) ROW "1 2 3 4 5 6 7 8\n", 1, RT_ERR_PARSE, 20, "expected 9", "found 8" },
	{ HIER MOT(2) "1 2 3 4 5 6 7 8 9 10\n" ROW, 1, RT_ERR_PARSE, 19, "expected 9", "found 10" },
	{ HIER MOT(3) ROW ROW, 1, RT_ERR_PARSE, 20, "truncated", "Frames says 3 but only 2" },
	{ HIER MOT(3) ROW ROW "\n\n", 1, RT_ERR_PARSE, 22, "truncated", "only 2" },
	{ HIER MOT(1) ROW ROW, 1, RT_ERR_PARSE, 20, "Frames says 1", "2 motion lines" },
	{ HIER MOT(1), 1, RT_ERR_PARSE, 18, "truncated", "only 0" },
	/* MOTION header */
	{ HIER, 1, RT_ERR_PARSE, 15, "no MOTION", NULL },
	{ HIER "MOTION\n", 1, RT_ERR_PARSE, 16, "Frames:", NULL },
	{ HIER "MOTION\nFrames 2\n", 1, RT_ERR_PARSE, 17, "Frames:", "'Frames'" },
	{ HIER "MOTION\nFrames: -1\n", 1, RT_ERR_PARSE, 17, "frame count", "'-1'" },
	{ HIER "MOTION\nFrames: 2.5\n", 1, RT_ERR_PARSE, 17, "frame count", "'2.5'" },
	{ HIER "MOTION\nFrames:\nFrame Time: 1\n", 1, RT_ERR_PARSE, 17, "without a value",
	  NULL },
	{ HIER "MOTION\nFrames: 99999999999999999999\n", 1, RT_ERR_LIMIT, 17,
	  "RT_BVH_MAX_FRAMES", "1200000" },
	{ HIER "MOTION\nFrames: 1200001\n", 1, RT_ERR_LIMIT, 17, "1200000", NULL },
	{ HIER "MOTION\nFrames: 2\nFrame Rate: 1\n", 1, RT_ERR_PARSE, 18, "Frame Time:", NULL },
	{ HIER "MOTION\nFrames: 2\nFrame Time: 0\n" ROW ROW, 1, RT_ERR_PARSE, 18, "positive",
	  NULL },
	{ HIER "MOTION\nFrames: 2\nFrame Time: -0.03\n" ROW ROW, 1, RT_ERR_PARSE, 18, "positive",
	  NULL },
	{ HIER "MOTION\nFrames: 2\nFrame Time: nan\n" ROW ROW, 1, RT_ERR_PARSE, 18, "'nan'",
	  "Frame Time" },
	{ HIER "MOTION\nFrames: 2\nFrame Time: 1e400\n" ROW ROW, 1, RT_ERR_PARSE, 18, "range",
	  NULL },
	{ HIER "MOTION\nFrames: 2\nFrame Time: inf\n" ROW ROW, 1, RT_ERR_PARSE, 18, "'inf'",
	  NULL },
	/* hierarchy */
	{ "", 1, RT_ERR_PARSE, 1, "empty", NULL },
	{ "\n  \n\t\n", 0, RT_ERR_PARSE, 1, "empty", NULL },
	{ "HIERARCHYX\n", 1, RT_ERR_PARSE, 1, "HIERARCHY", "'HIERARCHYX'" },
	{ "\nROOT Hips\n", 1, RT_ERR_PARSE, 2, "HIERARCHY", "'ROOT'" },
	{ "HIERARCHY\n", 0, RT_ERR_PARSE, 1, "end of file", "ROOT" },
	{ "HIERARCHY\nJOINT Hips\n", 0, RT_ERR_PARSE, 2, "ROOT", "'JOINT'" },
	{ "HIERARCHY\nROOT\n{\n", 0, RT_ERR_PARSE, 2, "without a name", NULL },
	{ "HIERARCHY\nROOT Hips\nOFFSET 0 0 0\n", 0, RT_ERR_PARSE, 3, "'{'", "'OFFSET'" },
	{ H_TOP "\tJOINT\n", 0, RT_ERR_PARSE, 6, "JOINT without a name", NULL },
	{ H_TOP "\tJOINT Chest\n\t{\n\t\tOFFSET 0 1 0\n\t\tCHANNELS 3 Zrotation Xrotation "
		"Wrotation\n",
	  0, RT_ERR_PARSE, 9, "unknown channel", "'Wrotation'" },
	{ H_TOP "\tJOINT Chest\n\t{\n\t\tOFFSET 0 1 0\n\t\tCHANNELS 3 Zrotation Xrotation\n", 0,
	  RT_ERR_PARSE, 9, "CHANNELS says 3", "lists 2" },
	{ H_TOP "\tJOINT Chest\n\t{\n\t\tOFFSET 0 1 0\n\t\tCHANNELS 2 Zrotation Xrotation "
		"Yrotation\n",
	  0, RT_ERR_PARSE, 9, "CHANNELS says 2", "lists 3" },
	{ H_TOP "\tJOINT Chest\n\t{\n\t\tOFFSET 0 1 0\n\t\tCHANNELS\n", 0, RT_ERR_PARSE, 9,
	  "CHANNELS", "count" },
	{ H_TOP "\tJOINT Chest\n\t{\n\t\tOFFSET 0 1 0\n\t\tCHANNELS three\n", 0, RT_ERR_PARSE, 9,
	  "CHANNELS count", "'three'" },
	{ H_TOP "\tJOINT Chest\n\t{\n\t\tOFFSET 0 1 0\n\t\tCHANNELS 7 a b c d e f g\n", 0,
	  RT_ERR_PARSE, 9, "more than 6", NULL },
	{ H_TOP "\tJOINT Chest\n\t{\n\t\tOFFSET 0 1 0\n\t\tCHANNELS 2 Xposition Xposition\n", 0,
	  RT_ERR_PARSE, 9, "duplicate channel", "'Xposition'" },
	{ H_TOP "\tJOINT Chest\n\t{\n\t\tOFFSET 0 1\n", 0, RT_ERR_PARSE, 8, "OFFSET needs 3",
	  "found 2" },
	{ H_TOP "\tJOINT Chest\n\t{\n\t\tOFFSET 0 1 0 4\n", 0, RT_ERR_PARSE, 8, "'4'", "OFFSET" },
	{ H_TOP "\tJOINT Chest\n\t{\n\t\tOFFSET 0 1 0\n\t\tOFFSET 0 1 0\n", 0, RT_ERR_PARSE, 9,
	  "second OFFSET", "'Chest'" },
	{ H_TOP "\tJOINT Chest\n\t{\n\t\tCHANNELS 0\n\t}\n}\n", 0, RT_ERR_PARSE, 6, "no OFFSET",
	  "'Chest'" },
	{ H_TOP "\tJOINT Hips\n", 0, RT_ERR_PARSE, 6, "duplicate joint name", "'Hips'" },
	{ H_TOP H_CHEST "\tJOINT Chest\n", 0, RT_ERR_PARSE, 15, "duplicate joint name", "'Chest'" },
	{ H_TOP "\tEnd Site\n\t{\n\t\tOFFSET 0 1 0\n\t}\n\tEnd Site\n", 0, RT_ERR_PARSE, 10,
	  "more than one End Site", "'Hips'" },
	{ H_TOP "\tEnd Site\n\t{\n\t\tOFFSET 0 1 0\n\t\tCHANNELS 0\n", 0, RT_ERR_PARSE, 9,
	  "'CHANNELS'", "End Site" },
	{ H_TOP "\tEnd Site\n\t{\n\t}\n", 0, RT_ERR_PARSE, 8, "End Site", "no OFFSET" },
	{ H_TOP "\tEnd Sight\n", 0, RT_ERR_PARSE, 6, "End Site", NULL },
	{ H_TOP "\tEnd Site\n", 0, RT_ERR_PARSE, 6, "end of file", "'{' after End Site" },
	{ H_TOP "\tEnd Site\n\t{\n\t\tOFFSET 0 0 0\n", 0, RT_ERR_PARSE, 8, "end of file",
	  "End Site of 'Hips'" },
	{ "HIERARCHY\nROOT Hi\x01ps\n", 0, RT_ERR_PARSE, 2, "control character", "\\x01" },
	{ H_TOP "\tWHATEVER 1\n", 0, RT_ERR_PARSE, 6, "unexpected 'WHATEVER'", "'Hips'" },
	/* braces */
	{ H_TOP H_CHEST MOT(2) ROW ROW, 1, RT_ERR_PARSE, 15, "unbalanced", "'MOTION'" },
	{ HIER "}\n" MOT(2) ROW ROW, 1, RT_ERR_PARSE, 16, "unbalanced", "'}'" },
	{ H_TOP H_CHEST, 0, RT_ERR_PARSE, 14, "end of file", "missing '}'" },
	{ H_TOP "\tJOINT Chest\n\t{\n\t\tOFFSET 0 1 0\n", 0, RT_ERR_PARSE, 8, "end of file",
	  "'Chest'" },
	{ H_TOP "\tJOINT Chest\n\tOFFSET 0 1 0\n", 0, RT_ERR_PARSE, 7, "'{'", NULL },
	{ HIER "ROOT Other\n{\n\tOFFSET 0 0 0\n}\n", 0, RT_ERR_PARSE, 16, "more than one ROOT",
	  NULL },
	{ HIER "junk\n", 0, RT_ERR_PARSE, 16, "MOTION", "'junk'" },
	{ HIER "MOTION extra\n", 1, RT_ERR_PARSE, 16, "'extra'", NULL },
};

/* "\n" -> "\r\n" (mode 1), "\r" (mode 2) or alternating LF / CRLF (3). */
static char *convert_eol(const char *s, int mode, size_t *len)
{
	char *o = malloc(2 * strlen(s) + 1), *p = o;
	int nth = 0;

	assert_non_null(o);
	for (; *s; s++) {
		if (*s != '\n') {
			*p++ = *s;
			continue;
		}
		if (mode == 1 || (mode == 3 && nth % 2))
			*p++ = '\r', *p++ = '\n';
		else if (mode == 2)
			*p++ = '\r';
		else
			*p++ = '\n';
		nth++;
	}
	*p = 0;
	*len = (size_t)(p - o);
	return o;
}

static void test_bad_inputs(void **state)
{
	size_t i;
	int mode;

	(void)state;
	for (mode = 0; mode < 4; mode++) {
		for (i = 0; i < sizeof bad / sizeof bad[0]; i++) {
			const struct bad *c = &bad[i];
			size_t len;
			char *text = convert_eol(c->text, mode, &len), want[32];
			rt_bvh b;
			rt_err err = { "" };
			int rc;

			memset(&b, 0xab, sizeof b);
			rc = rt_bvh_parse("t.bvh", text, len, c->need_motion, &b, &err);
			snprintf(want, sizeof want, "t.bvh:%d: ", c->line);
			if (rc != c->code || strncmp(err.msg, want, strlen(want)) != 0 ||
			    !strstr(err.msg, c->key1) || (c->key2 && !strstr(err.msg, c->key2))) {
				print_error("case %zu (eol mode %d): rc %s, msg '%s'; want %s, "
					    "'%s...' with '%s' '%s'\n",
					    i, mode, rt_status_name(rc), err.msg,
					    rt_status_name(c->code), want, c->key1,
					    c->key2 ? c->key2 : "");
				fail();
			}
			/* failure leaves *out empty */
			{
				static const rt_bvh zero;
				assert_memory_equal(&b, &zero, sizeof b);
			}
			free(text);
		}
	}
}

/* A root with nchild children, one 4-line JOINT block each from line 6. */
static char *flat_skeleton(int nchild, size_t *len)
{
	static const char head[] = "HIERARCHY\nROOT r\n{\n\tOFFSET 0 0 0\n\tCHANNELS 0\n";
	size_t cap = sizeof head + 64 * (size_t)nchild + 8, n = 0;
	char *t = malloc(cap);
	int i;

	assert_non_null(t);
	n += (size_t)snprintf(t + n, cap - n, "%s", head);
	for (i = 0; i < nchild; i++)
		n += (size_t)snprintf(t + n, cap - n,
				      "\tJOINT j%d\n\t{\n\t\tOFFSET 0 1 0\n\t}\n", i);
	n += (size_t)snprintf(t + n, cap - n, "}\n");
	*len = n;
	return t;
}

static void test_too_many_joints(void **state)
{
	rt_bvh b;
	rt_err err;
	size_t n;
	char *t;

	(void)state;
	/* 129 joints: the 129th (JOINT j127) is on line 6 + 127 * 4 */
	t = flat_skeleton(RT_MAX_JOINTS, &n);
	assert_int_equal(rt_bvh_parse("many.bvh", t, n, 0, &b, &err), RT_ERR_LIMIT);
	assert_non_null(strstr(err.msg, "many.bvh:514: "));
	assert_non_null(strstr(err.msg, "128"));
	assert_non_null(strstr(err.msg, "RT_MAX_JOINTS"));
	free(t);

	/* exactly RT_MAX_JOINTS is fine */
	t = flat_skeleton(RT_MAX_JOINTS - 1, &n);
	assert_int_equal(rt_bvh_parse("many.bvh", t, n, 0, &b, &err), 0);
	assert_int_equal(b.skel.njoints, RT_MAX_JOINTS);
	rt_bvh_free(&b);
	free(t);
}

static void test_long_name(void **state)
{
	char t[512];
	rt_bvh b;
	rt_err err;
	int n;

	(void)state;
	n = snprintf(t, sizeof t, "HIERARCHY\nROOT %0*d\n{\n\tOFFSET 0 0 0\n}\n", RT_NAME_LEN, 0);
	assert_int_equal(rt_bvh_parse("n.bvh", t, (size_t)n, 0, &b, &err), RT_ERR_LIMIT);
	assert_non_null(strstr(err.msg, "n.bvh:2: "));
	assert_non_null(strstr(err.msg, "63"));
	n = snprintf(t, sizeof t, "HIERARCHY\nROOT %0*d\n{\n\tOFFSET 0 0 0\n}\n",
		     RT_NAME_LEN - 1, 0);
	assert_int_equal(rt_bvh_parse("n.bvh", t, (size_t)n, 0, &b, &err), 0);
	assert_int_equal(strlen(b.skel.joints[0].name), RT_NAME_LEN - 1);
	rt_bvh_free(&b);
}

/* ---- accepted variants ----------------------------------------------- */

static void parse_ok(const char *text, size_t len, int need_motion, rt_bvh *b)
{
	rt_err err = { "" };
	int rc = rt_bvh_parse("ok.bvh", text, len, need_motion, b, &err);

	if (rc)
		print_error("%s\n", err.msg);
	assert_int_equal(rc, 0);
}

static void test_good_variants(void **state)
{
	static const char odd_numbers[] = HIER "MOTION\nFrames:\t1\t\nFrame Time:\t.0083333 \n"
					       ".5 5. +1 -2 1E+2 1.87e-05 -0 0000.25 3e0 \t\n";
	static const double want[9] = { 0.5, 5, 1, -2, 100, 1.87e-05, 0, 0.25, 3 };
	rt_bvh b;
	size_t len;
	int mode, k;

	(void)state;
	for (mode = 0; mode < 4; mode++) {
		char *t = convert_eol(odd_numbers, mode, &len);
		parse_ok(t, len, 1, &b);
		assert_int_equal(b.nframes, 1);
		assert_int_equal(b.skel.njoints, 2);
		assert_int_equal(b.skel.nchannels, 9);
		assert_true(b.frame_time == 0.0083333);
		for (k = 0; k < 9; k++)
			assert_true(b.motion[k] == want[k]);
		assert_true(b.skel.joints[1].has_end);
		assert_true(b.skel.joints[1].end_offset[1] == 1);
		rt_bvh_free(&b);
		free(t);
	}

	/* no final line end, BOM, lower-case keywords, "{" on the name line,
	 * a name with a space, a joint without CHANNELS, zero offsets */
	{
		static const char t[] = "\xef\xbb\xbfhierarchy\nroot Hips {\n  offset 0 0 0\n"
					"  channels 3 xposition YPOSITION Zposition\n"
					"  joint Left Arm\n  {\n    OFFSET 0 0 0\n"
					"    End site\n    {\n      OFFSET 0 0 0\n    }\n  }\n"
					"}\nmotion\nframes: 2\nframe time: 0.5\n1 2 3\n4 5 6";
		parse_ok(t, sizeof t - 1, 1, &b);
		assert_string_equal(b.skel.joints[0].name, "Hips");
		assert_string_equal(b.skel.joints[1].name, "Left Arm");
		assert_int_equal(b.skel.joints[1].nchan, 0);
		assert_int_equal(b.skel.nchannels, 3);
		assert_int_equal(b.nframes, 2);
		assert_true(b.motion[5] == 6);
		rt_bvh_free(&b);
	}

	/* hierarchy only: fine without need_motion */
	parse_ok(HIER, strlen(HIER), 0, &b);
	assert_int_equal(b.nframes, 0);
	assert_null(b.motion);
	assert_int_equal(b.skel.nchannels, 9);
	rt_bvh_free(&b);

	/* but a MOTION section, if present, is still checked */
	{
		rt_err err;
		static const char t[] = HIER MOT(2) ROW;
		assert_int_equal(rt_bvh_parse("x", t, sizeof t - 1, 0, &b, &err), RT_ERR_PARSE);
	}

	/* Frames: 0 is a valid, empty take */
	parse_ok(HIER MOT(0), strlen(HIER MOT(0)), 1, &b);
	assert_int_equal(b.nframes, 0);
	rt_bvh_free(&b);

	/* the text need not be NUL-terminated: parse a prefix of a longer
	 * buffer that continues with garbage */
	{
		static const char t[] = GOOD "garbage that is not BVH";
		parse_ok(t, strlen(GOOD), 1, &b);
		assert_int_equal(b.nframes, 2);
		rt_bvh_free(&b);
	}
}

/* ---- files ----------------------------------------------------------- */

static char *write_temp(const char *text)
{
	char *path = strdup("/tmp/test_bvh_XXXXXX");
	int fd;

	assert_non_null(path);
	fd = mkstemp(path);
	assert_true(fd >= 0);
	assert_int_equal(write(fd, text, strlen(text)), (ssize_t)strlen(text));
	close(fd);
	return path;
}

static void test_load_files(void **state)
{
	rt_skeleton *sk = calloc(1, sizeof *sk);
	rt_bvh b;
	rt_err err;
	char *path;

	(void)state;
	assert_non_null(sk);

	/* HIERARCHY only: rt_bvh_load refuses, rt_bvh_load_skeleton accepts */
	path = write_temp(HIER);
	assert_int_equal(rt_bvh_load(path, &b, &err), RT_ERR_PARSE);
	assert_non_null(strstr(err.msg, path));
	assert_non_null(strstr(err.msg, ":15: "));
	assert_non_null(strstr(err.msg, "MOTION"));
	assert_int_equal(rt_bvh_load_skeleton(path, sk, &err), 0);
	assert_int_equal(sk->njoints, 2);
	assert_int_equal(sk->nchannels, 9);
	assert_string_equal(sk->joints[1].name, "Chest");
	unlink(path);
	free(path);

	/* the skeleton reader stops at MOTION and does not read the frames */
	path = write_temp(HIER MOT(5) "not numbers at all\n");
	assert_int_equal(rt_bvh_load_skeleton(path, sk, &err), 0);
	assert_int_equal(sk->njoints, 2);
	unlink(path);
	free(path);

	/* but it does check the hierarchy */
	path = write_temp(H_TOP);
	memset(sk, 0x5a, sizeof *sk);
	assert_int_equal(rt_bvh_load_skeleton(path, sk, &err), RT_ERR_PARSE);
	assert_non_null(strstr(err.msg, "end of file"));
	{
		static const rt_skeleton zero;
		assert_memory_equal(sk, &zero, sizeof *sk);
	}
	unlink(path);
	free(path);

	/* missing file / directory */
	assert_int_equal(rt_bvh_load("/nonexistent/x.bvh", &b, &err), RT_ERR_IO);
	assert_non_null(strstr(err.msg, "/nonexistent/x.bvh"));
	assert_int_equal(rt_bvh_load_skeleton("/nonexistent/x.bvh", sk, &err), RT_ERR_IO);
	assert_int_equal(rt_bvh_load("/tmp", &b, &err), RT_ERR_IO);
	free(sk);
}

/* ---- writer ---------------------------------------------------------- */

static char *write_mem(const rt_skeleton *s, const double *m, int nframes, double ft, size_t *len)
{
	char *buf = NULL;
	FILE *f = open_memstream(&buf, len);

	assert_non_null(f);
	assert_int_equal(rt_bvh_write(f, s, m, nframes, ft), 0);
	assert_int_equal(fclose(f), 0);
	return buf;
}

static void round_trip(const char *path)
{
	rt_bvh *a = load(path), b;
	size_t len, v;
	char *text = write_mem(&a->skel, a->motion, a->nframes, a->frame_time, &len);

	assert_null(memchr(text, '\r', len));
	parse_ok(text, len, 1, &b);
	assert_same_skeleton(&a->skel, &b.skel);
	assert_int_equal(a->nframes, b.nframes);
	assert_close(a->frame_time, b.frame_time);
	for (v = 0; v < (size_t)a->nframes * (size_t)a->skel.nchannels; v++)
		assert_close(a->motion[v], b.motion[v]);
	rt_bvh_free(&b);
	unload(a);
	free(text);
}

static void test_round_trip_fixtures(void **state)
{
	size_t i;

	(void)state;
	for (i = 0; i < NFIX; i++)
		round_trip(fixtures[i]);
}

static void test_round_trip_shared(void **state)
{
	static const char *const files[] = {
		RT_SHARED_MOCAP "/cmu-mb_13_29.bvh",
		RT_SHARED_MOCAP "/dataset-1_bow_normal_001.bvh",
	};
	size_t i;
	int n = 0;

	(void)state;
	for (i = 0; i < sizeof files / sizeof files[0]; i++) {
		if (access(files[i], R_OK) != 0)
			continue;
		round_trip(files[i]);
		n++;
	}
	if (n == 0)
		skip();
}

static void test_write_format(void **state)
{
	static const char want[] = "HIERARCHY\n"
				   "ROOT Hips\n"
				   "{\n"
				   "\tOFFSET 0.000000 0.000000 0.000000\n"
				   "\tCHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation "
				   "Xrotation\n"
				   "\tJOINT Chest\n"
				   "\t{\n"
				   "\t\tOFFSET 0.000000 1.000000 0.000000\n"
				   "\t\tCHANNELS 3 Zrotation Xrotation Yrotation\n"
				   "\t\tEnd Site\n"
				   "\t\t{\n"
				   "\t\t\tOFFSET 0.000000 1.000000 0.000000\n"
				   "\t\t}\n"
				   "\t}\n"
				   "}\n"
				   "MOTION\n"
				   "Frames: 2\n"
				   "Frame Time: 0.0333333\n"
				   "1.000000 2.000000 3.000000 4.000000 5.000000 6.000000 7.000000 "
				   "8.000000 9.000000\n"
				   "1.000000 2.000000 3.000000 4.000000 5.000000 6.000000 7.000000 "
				   "8.000000 9.000000\n";
	static const char in[] = GOOD;
	rt_bvh b;
	size_t len;
	char *text;

	(void)state;
	parse_ok(in, sizeof in - 1, 1, &b);
	text = write_mem(&b.skel, b.motion, b.nframes, b.frame_time, &len);
	assert_int_equal(len, strlen(want));
	assert_string_equal(text, want);
	free(text);
	rt_bvh_free(&b);
}

/* A skeleton whose index order is breadth-first, not depth-first: the
 * writer must emit joints and motion columns in file (DFS) order. */
static void test_write_bfs_order(void **state)
{
	rt_skeleton *s = calloc(1, sizeof *s);
	static const int parent[4] = { -1, 0, 0, 1 };
	double m[4] = { 10, 20, 30, 40 }; /* one Xrotation per joint */
	rt_bvh b;
	size_t len;
	char *text;
	int i;

	(void)state;
	assert_non_null(s);
	s->njoints = 4;
	s->nchannels = 4;
	for (i = 0; i < 4; i++) {
		snprintf(s->joints[i].name, RT_NAME_LEN, "j%d", i);
		s->joints[i].parent = parent[i];
		s->joints[i].offset[1] = i;
		s->joints[i].nchan = 1;
		s->joints[i].chan[0] = RT_CH_XROT;
		s->joints[i].chan_base = i;
	}
	text = write_mem(s, m, 1, 0.5, &len);
	parse_ok(text, len, 1, &b);
	/* file order: j0, j1, j3, j2 */
	assert_string_equal(b.skel.joints[2].name, "j3");
	assert_int_equal(b.skel.joints[2].parent, 1);
	assert_string_equal(b.skel.joints[3].name, "j2");
	assert_int_equal(b.skel.joints[3].parent, 0);
	assert_true(b.motion[2] == 40);
	assert_true(b.motion[3] == 30);
	assert_true(b.skel.joints[2].offset[1] == 3);
	rt_bvh_free(&b);
	free(text);
	free(s);
}

static void test_write_errors(void **state)
{
	rt_bvh b;
	FILE *f;
	double saved;

	(void)state;
	parse_ok(GOOD, strlen(GOOD), 1, &b);

	/* a stream that cannot be written */
	f = fopen("/dev/null", "r");
	assert_non_null(f);
	assert_int_equal(rt_bvh_write(f, &b.skel, b.motion, b.nframes, b.frame_time), RT_ERR_IO);
	fclose(f);

	/* invalid arguments: nothing is written */
	f = tmpfile();
	assert_non_null(f);
	saved = b.motion[4];
	b.motion[4] = NAN;
	assert_int_equal(rt_bvh_write(f, &b.skel, b.motion, b.nframes, b.frame_time),
			 RT_ERR_INVALID);
	b.motion[4] = saved;
	assert_int_equal(rt_bvh_write(f, &b.skel, b.motion, b.nframes, 0.0), RT_ERR_INVALID);
	assert_int_equal(rt_bvh_write(f, &b.skel, NULL, b.nframes, 0.1), RT_ERR_INVALID);
	assert_int_equal(ftell(f), 0);
	fclose(f);
	rt_bvh_free(&b);
}

int main(void)
{
	const struct CMUnitTest tests[] = {
		cmocka_unit_test(test_shared_files),
		cmocka_unit_test(test_fixtures),
		cmocka_unit_test(test_fixtures_match_originals),
		cmocka_unit_test(test_fixture_values),
		cmocka_unit_test(test_fixture_line_numbers),
		cmocka_unit_test(test_bad_inputs),
		cmocka_unit_test(test_too_many_joints),
		cmocka_unit_test(test_long_name),
		cmocka_unit_test(test_good_variants),
		cmocka_unit_test(test_load_files),
		cmocka_unit_test(test_round_trip_fixtures),
		cmocka_unit_test(test_round_trip_shared),
		cmocka_unit_test(test_write_format),
		cmocka_unit_test(test_write_bfs_order),
		cmocka_unit_test(test_write_errors),
	};

	return cmocka_run_group_tests(tests, NULL, NULL);
}
