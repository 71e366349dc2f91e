/* libFuzzer target: the BVH reader (daemon/core/rt_bvh.c), with the
 * write -> read round trip as an invariant (issue 19):
 *  - whatever the reader accepts, rt_bvh_write_check accepts and
 *    rt_bvh_write writes;
 *  - what was written reads back: same skeleton (names, parents, channels,
 *    End Sites; offsets and values within %.6f's 5e-7 plus a double's
 *    spacing at 1e9), same frame count, the Frame Time exactly;
 *  - writing what was read back gives the same bytes;
 *  - the recorder's path (rt_bvh_write_header + rt_bvh_write_frame, the
 *    count patched in place) reads back as the same motion.
 * Any violation aborts (a crash for libFuzzer).
 */
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "rt_bvh.h"

#define TOL 6.2e-7

static void die(const char *what)
{
	fprintf(stderr, "fuzz_bvh: invariant broken: %s\n", what);
	abort();
}

static char *write_mem(const rt_bvh *b, size_t *len)
{
	char *buf = NULL;
	FILE *f = open_memstream(&buf, len);
	if (!f)
		abort();
	int rc = rt_bvh_write(f, &b->skel, b->motion, b->nframes, b->frame_time);
	if (fclose(f) != 0 || rc != 0)
		die("rt_bvh_write refused what the reader accepted");
	return buf;
}

static void same(const rt_bvh *a, const rt_bvh *b)
{
	if (a->skel.njoints != b->skel.njoints || a->skel.nchannels != b->skel.nchannels ||
	    a->nframes != b->nframes || a->frame_time != b->frame_time)
		die("shape or Frame Time changed");
	for (int i = 0; i < a->skel.njoints; i++) {
		const rt_joint *x = &a->skel.joints[i], *y = &b->skel.joints[i];
		if (strcmp(x->name, y->name) || x->parent != y->parent || x->nchan != y->nchan ||
		    x->has_end != y->has_end || memcmp(x->chan, y->chan, (size_t)x->nchan))
			die("joint changed");
		for (int k = 0; k < 3; k++)
			if (!(fabs(x->offset[k] - y->offset[k]) <= TOL) ||
			    (x->has_end && !(fabs(x->end_offset[k] - y->end_offset[k]) <= TOL)))
				die("offset changed");
	}
	for (size_t v = 0; v < (size_t)a->nframes * (size_t)a->skel.nchannels; v++)
		if (!(fabs(a->motion[v] - b->motion[v]) <= TOL))
			die("motion value changed");
}

static void streamed(const rt_bvh *a, const char *ref, size_t reflen)
{
	char *buf = NULL, cnt[RT_BVH_COUNT_WIDTH + 1];
	size_t len;
	long count_at, time_at;
	FILE *f = open_memstream(&buf, &len);
	if (!f)
		abort();
	if (rt_bvh_write_header(f, &a->skel, a->frame_time, &count_at, &time_at))
		die("rt_bvh_write_header refused");
	for (long fr = 0; fr < a->nframes; fr++)
		if (rt_bvh_write_frame(f, &a->skel, a->motion + fr * a->skel.nchannels))
			die("rt_bvh_write_frame refused");
	if (fclose(f) != 0 || rt_bvh_format_count(cnt, a->nframes))
		die("stream");
	memcpy(buf + count_at, cnt, RT_BVH_COUNT_WIDTH);
	rt_bvh b;
	rt_err err;
	if (rt_bvh_parse("streamed", buf, len, 1, &b, &err)) {
		fprintf(stderr, "%s\n", err.msg);
		die("the streamed file does not read");
	}
	/* the same text as rt_bvh_write's, but for the padding */
	rt_bvh c;
	if (rt_bvh_parse("ref", ref, reflen, 1, &c, &err))
		die("reference");
	same(&c, &b);
	rt_bvh_free(&b);
	rt_bvh_free(&c);
	free(buf);
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
	rt_bvh a, b;
	rt_err err;

	if (rt_bvh_parse("fuzz.bvh", (const char *)data, size, 0, &a, &err))
		return 0;
	/* no MOTION section (need_motion 0): the skeleton alone */
	int nomotion = a.frame_time == 0;
	if (rt_bvh_write_check(&a.skel, a.motion, a.nframes, nomotion ? 1 : a.frame_time,
			       &err)) {
		fprintf(stderr, "%s\n", err.msg);
		die("rt_bvh_write_check refused what the reader accepted");
	}
	if (nomotion) {
		rt_bvh_free(&a);
		return 0;
	}
	size_t l1, l2;
	char *t1 = write_mem(&a, &l1);
	if (rt_bvh_parse("written", t1, l1, 1, &b, &err)) {
		fprintf(stderr, "%s\n", err.msg);
		die("what was written does not read");
	}
	same(&a, &b);
	char *t2 = write_mem(&b, &l2);
	if (l1 != l2 || memcmp(t1, t2, l1))
		die("writing what was read back changed the bytes");
	streamed(&a, t1, l1);
	rt_bvh_free(&a);
	rt_bvh_free(&b);
	free(t1);
	free(t2);
	return 0;
}
