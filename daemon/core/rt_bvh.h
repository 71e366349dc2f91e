/* retargetd core: BVH reading and writing.
 *
 * The reader accepts what real exporters write: 3 or 6 channels on any
 * joint, any rotation order per joint, End Sites, zero-length offsets, mixed
 * CRLF/LF, tabs, numbers like ".0083333" or "1.87e-05", trailing spaces. It
 * is strict about everything else: counts must agree, every motion line must
 * carry exactly one value per channel, numbers must be finite decimals (no
 * "nan", "inf", hex). Errors name the file, the line and what was wrong.
 */
#ifndef RT_BVH_H
#define RT_BVH_H

#include <stdio.h>

#include "rt_skeleton.h"

/* Upper bound on frames accepted by the reader (a sanity limit against a
 * lying "Frames:" line, not a memory budget: ~ 2.8 h at 120 Hz). */
#define RT_BVH_MAX_FRAMES 1200000

typedef struct rt_bvh {
	rt_skeleton skel;
	int nframes;
	double frame_time; /* seconds */
	double *motion;	   /* nframes * skel.nchannels, row-major, owned */
} rt_bvh;

/* Parse a whole BVH file. On success returns 0 and fills *out (free it with
 * rt_bvh_free). On failure returns a negative rt_status, *out is left empty
 * and err holds "PATH:LINE: what was wrong". */
int rt_bvh_load(const char *path, rt_bvh *out, rt_err *err);

/* Parse only the HIERARCHY (the MOTION section may be absent). */
int rt_bvh_load_skeleton(const char *path, rt_skeleton *out, rt_err *err);

/* Parse from memory; name is used in messages. len bytes, need not be
 * NUL-terminated. need_motion: 1 to require a MOTION section. */
int rt_bvh_parse(const char *name, const char *text, size_t len,
		 int need_motion, rt_bvh *out, rt_err *err);

void rt_bvh_free(rt_bvh *b);

/* Write skeleton s and nframes frames of motion (nframes * s.nchannels
 * values) to f. Numbers are written with enough digits to round-trip a
 * float (%.6f for angles, %.6g... see rt_bvh.c). Returns 0 or RT_ERR_IO. */
int rt_bvh_write(FILE *f, const rt_skeleton *s, const double *motion,
		 int nframes, double frame_time);

#endif
