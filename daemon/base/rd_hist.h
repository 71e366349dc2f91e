/* retargetd: fixed-size latency histograms.
 *
 * Log-linear buckets over microseconds: 1 us wide below 64 us, then 32
 * buckets per power of two (at most ~3% wide) up to ~2^26 us (67 s);
 * larger values land in the last bucket. Adding a sample is a few integer
 * operations and never allocates, so every frame of every stream can be
 * counted; a percentile is read back as the upper edge of its bucket.
 */
#ifndef RD_HIST_H
#define RD_HIST_H

#include <stdint.h>

#define RD_HIST_LINEAR 64 /* 1-us buckets below this */
#define RD_HIST_SUB 32	  /* buckets per octave above it */
#define RD_HIST_OCTAVES 20
#define RD_HIST_BUCKETS (RD_HIST_LINEAR + RD_HIST_SUB * RD_HIST_OCTAVES)

typedef struct rd_hist {
	uint64_t n;
	double max_us;
	uint32_t count[RD_HIST_BUCKETS];
} rd_hist;

void rd_hist_reset(rd_hist *h);
void rd_hist_add(rd_hist *h, double us);
/* The q-quantile (0 < q <= 1) in microseconds; 0 when empty. */
double rd_hist_quantile(const rd_hist *h, double q);

#endif
