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

/* What the reader accepts and the writer writes (each refuses the rest with
 * a message, so whatever one accepts the other handles): every OFFSET and
 * motion value within +-RT_BVH_MAX_ABS (a kilometre in millimetres, 1e9
 * degrees: no real take comes near it, and %.6f of it reads back), a Frame
 * Time in [RT_BVH_MIN_FRAME_TIME, RT_BVH_MAX_FRAME_TIME] seconds (1 MHz to
 * one frame an hour). */
#define RT_BVH_MAX_ABS 1e9
#define RT_BVH_MIN_FRAME_TIME 1e-6
#define RT_BVH_MAX_FRAME_TIME 3600.0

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
 * values) to f. OFFSETs and motion values are written %.6f (absolute
 * precision 5e-7; writing what was read and reading it again gives the same
 * bytes), the Frame Time with the fewest digits that read back exactly.
 * Returns 0, RT_ERR_IO if the stream failed, RT_ERR_NOMEM, or
 * RT_ERR_INVALID (nothing written) for what rt_bvh_write_check refuses. */
int rt_bvh_write(FILE *f, const rt_skeleton *s, const double *motion,
		 int nframes, double frame_time);

/* 0 if rt_bvh_write would write s, motion and frame_time as a file the
 * reader accepts; else RT_ERR_INVALID with err saying what is wrong (a
 * skeleton that is not one well-ordered tree, a joint name the reader would
 * read differently, a non-finite or out-of-range value naming its frame,
 * joint and channel, a Frame Time out of range). err may be NULL. */
int rt_bvh_write_check(const rt_skeleton *s, const double *motion, int nframes,
		       double frame_time, rt_err *err);

/* Write only the HIERARCHY, "MOTION", a "Frames:" line whose count is
 * padded to RT_BVH_COUNT_WIDTH characters and a "Frame Time:" line whose
 * value is padded to RT_BVH_TIME_WIDTH, for a recorder that appends frames
 * as they come (rt_bvh_write_frame) and fixes both up in place later
 * (rt_bvh_format_count / rt_bvh_format_time give the same widths). The
 * offsets of the two fields in what was written are stored in *count_at
 * and *time_at. Returns what rt_bvh_write returns. */
#define RT_BVH_COUNT_WIDTH 10
#define RT_BVH_TIME_WIDTH 24
int rt_bvh_write_header(FILE *f, const rt_skeleton *s, double frame_time,
			long *count_at, long *time_at);
/* One motion line (s->nchannels values of row, in the header's order).
 * Values are checked as rt_bvh_write_check does: RT_ERR_INVALID writes
 * nothing. */
int rt_bvh_write_frame(FILE *f, const rt_skeleton *s, const double *row);
/* The padded fields (buf of at least width + 1 bytes): 0, or -1 if the
 * value does not fit or is out of range. */
int rt_bvh_format_count(char *buf, long nframes);
int rt_bvh_format_time(char *buf, double frame_time);

#endif
