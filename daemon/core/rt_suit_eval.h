/* retargetd core: how well a simulated suit does (retarget --distances
 * --report, the tests): the pose retargeted from the suit's simulated
 * distances beside the pose retargeted from the true positions. */
#ifndef RT_SUIT_EVAL_H
#define RT_SUIT_EVAL_H

#include <stdint.h>

#include "rt_retarget.h"
#include "rt_sensor_model.h"
#include "rt_suit.h"

/* ------------------------------------------------------------ evaluation
 *
 * How close the pose retargeted from a suit's distances comes to the pose
 * retargeted from the true positions of the same take: both retargeters
 * run side by side on every frame (the same rig and options), the suit's
 * measurements simulated from the take's forward kinematics. Errors are
 * over the target's joints (the dummy root excluded), in metres. */
typedef struct rt_suit_eval {
	long frames;
	double aligned_mean;	/* mean joint error after a rigid fit, per frame */
	double aligned_p95;	/* 95th percentile of the per-frame mean */
	double unaligned_mean;	/* without the fit (meaningful with anchors) */
	double unaligned_p95;
	double solve_us_mean;	/* distance solve, per frame */
	double pairs_mean;	/* live measured pairs per frame */
	long flips;		/* mirror images caught */
	long anchored_frames;
	double joint_err[RT_MAX_JOINTS]; /* mean aligned error of each target joint */
	/* temporal figures, against the pose retargeted from positions: */
	double jitter_ratio;	/* mean joint acceleration, ours / theirs */
	double latency_frames;	/* the lag (quarter frames, 0..4) at which
				   ours is closest to theirs, after a rigid fit */
	long mirrored_frames;	/* frames with a hinge mirrored against
				   theirs (rt_hinge_mirrored, after a rigid fit) */
	double blocked;		/* uwb: fraction of links blocked by the body */
	/* cost, the two side by side frame by frame (the same load): the
	 * thread's CPU time of a whole frame (rt_retarget_frame /
	 * rt_retarget_distances: no time lost to other work on a loaded
	 * machine), p50, p99 (frames after the first) and the first frame,
	 * microseconds */
	double pos_us[3], dist_us[3];
} rt_suit_eval;

/* Run it over frames [0, nframes) of motion (the rig's source channels)
 * at frame_time seconds per frame. metres_per_unit converts the wearer's
 * units to metres. Allocates (not for the hot path). */
int rt_suit_evaluate(const rt_rig *rig, const rt_retarget_opts *o, const rt_suit *suit,
		     const double *motion, int nframes, double frame_time, double sigma,
		     double dropout, uint64_t seed, double metres_per_unit,
		     rt_suit_eval *out, rt_err *err);
/* The same with a noise model; ns->units_per_m and ns->frame_time as
 * for rt_sensor_init. */
int rt_suit_evaluate_model(const rt_rig *rig, const rt_retarget_opts *o, const rt_suit *suit,
			   const double *motion, int nframes, double frame_time,
			   const rt_noise_spec *ns, double metres_per_unit,
			   rt_suit_eval *out, rt_err *err);

#endif
