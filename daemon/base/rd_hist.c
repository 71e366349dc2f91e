#include "rd_hist.h"

#include <string.h>

void rd_hist_reset(rd_hist *h) { memset(h, 0, sizeof *h); }

static int bucket_of(uint64_t v)
{
	if (v < RD_HIST_LINEAR)
		return (int)v;
	/* octave o: [64 2^o, 64 2^(o+1)), split into RD_HIST_SUB buckets */
	int msb = 63 - __builtin_clzll(v); /* >= 6 */
	int o = msb - 6;
	if (o >= RD_HIST_OCTAVES)
		return RD_HIST_BUCKETS - 1;
	int sub = (int)((v >> (msb - 5)) & (RD_HIST_SUB - 1)); /* the 5 bits below the msb */
	return RD_HIST_LINEAR + o * RD_HIST_SUB + sub;
}

/* Upper edge of bucket b, in microseconds. */
static double bucket_top(int b)
{
	if (b < RD_HIST_LINEAR)
		return b + 1;
	int o = (b - RD_HIST_LINEAR) / RD_HIST_SUB;
	int sub = (b - RD_HIST_LINEAR) % RD_HIST_SUB;
	double base = (double)RD_HIST_LINEAR * (double)(1ull << o);
	return base + base * (sub + 1) / RD_HIST_SUB;
}

void rd_hist_add(rd_hist *h, double us)
{
	if (!(us >= 0)) /* NaN, negative (clock skew) */
		us = 0;
	uint64_t v = us >= 1e15 ? (uint64_t)1e15 : (uint64_t)us;
	h->count[bucket_of(v)]++;
	h->n++;
	if (us > h->max_us)
		h->max_us = us;
}

double rd_hist_quantile(const rd_hist *h, double q)
{
	if (!h->n)
		return 0;
	uint64_t want = (uint64_t)(q * (double)h->n + 0.999999);
	if (want < 1)
		want = 1;
	uint64_t acc = 0;
	for (int b = 0; b < RD_HIST_BUCKETS; b++) {
		acc += h->count[b];
		if (acc >= want) {
			double top = bucket_top(b);
			return top < h->max_us ? top : h->max_us;
		}
	}
	return h->max_us;
}
