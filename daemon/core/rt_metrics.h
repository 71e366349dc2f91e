/* retargetd core: quality figures of a retargeted motion (retarget
 * --report), computed on points (rt_rig.h) of the output against the
 * source, frame by frame. Histograms keep memory bounded however long the
 * take; percentiles have a resolution of RT_METRICS_BIN.
 */
#ifndef RT_METRICS_H
#define RT_METRICS_H

#include "rt_rig.h"

#define RT_METRICS_BINS 20000
#define RT_METRICS_BIN 1e-4 /* histogram bin width (normalised distance) */

typedef struct rt_quality {
	long frames;
	long close_samples; /* (pair, frame) samples that were close pairs */
	double close_mean;  /* mean |d/tau (out) - d/tau (src)| over close pairs */
	double close_p95;
	double all_mean; /* the same over all pairs, weighted by omega */
	double all_p95;
	double bone_err_max; /* max relative bone-length error */
	double jitter_ratio; /* mean joint acceleration, out / source */
	long mirrored_frames; /* frames with an elbow or knee bent the wrong way
				 (rt_metrics_wrong_way) */
	long pop_frames;      /* frames whose summed point acceleration is over
				 RT_POP_RATIO x the source's */
	double pop_max;	      /* the largest such ratio of a frame */
} rt_quality;

typedef struct rt_metrics {
	const rt_rig *rig;
	long frames;
	double close_sum, all_sum, all_wsum;
	long close_n;
	double bone_err_max;
	double acc_out, acc_src;
	long acc_n;
	long mirrored;
	long pops;
	double pop_max;
	double (*hist)[2]; /* [bin][0: close count, 1: weighted all] */
	double (*prev)[4][3]; /* per point: src t-1, src t-2, out t-1, out t-2 */
} rt_metrics;

int rt_metrics_init(rt_metrics *m, const rt_rig *rig, rt_err *err);
void rt_metrics_free(rt_metrics *m);
/* Add one frame: source points and output points (np each). */
void rt_metrics_add(rt_metrics *m, const double (*src)[3],
		    const double (*out)[3]);
void rt_metrics_result(const rt_metrics *m, rt_quality *q);

/* Limb hinge h of the rig (an index into rig->hinge) is bent the wrong
 * way in out: clearly bent in both (the middle point more than
 * RT_WRONG_BEND x the upper bone's length off the line through its
 * neighbours) and the two bend directions (those offsets) more than 120
 * degrees apart. */
#define RT_WRONG_BEND 0.10
#define RT_WRONG_COS (-0.5)
int rt_metrics_wrong_way(const rt_rig *rig, int h, const double (*src)[3],
			 const double (*out)[3]);

/* A pop: a frame whose acceleration summed over the points (second
 * difference of positions, from the third frame on) is over this many
 * times the source's. */
#define RT_POP_RATIO 20.0

/* 1 if any elbow or knee of the rig (rig->limb) is bent the wrong way. */
int rt_metrics_any_mirrored(const rt_rig *rig, const double (*src)[3],
			    const double (*out)[3]);

#endif
