/* retarget: avatars (.vrm / .glb / .gltf) as the target of the offline tool.
 *
 * The rig's target is the source's tree with the avatar's proportions
 * (rt_avatar_rig); every retargeted frame of it becomes a frame of the
 * avatar's humanoid skeleton, written as BVH (joint names = VRM bone
 * names, metres) or as VRM Animation (.vrma: glTF 2.0 + VRMC_vrm_animation).
 */
#ifndef AVATAR_OUT_H
#define AVATAR_OUT_H

#include <stdio.h>

#include "rt_avatar.h"

typedef enum avatar_format { AVATAR_FMT_AUTO = 0, AVATAR_FMT_BVH, AVATAR_FMT_VRMA } avatar_format;

typedef struct avatar_target {
	rt_avatar a;
	rt_humanoid_map hm;
	rt_avatar_rig ar;
} avatar_target;

/* Load the avatar at path (node_map_path: an optional "NODE BONE" file
 * for a plain glTF), map the source skeleton src onto its humanoid
 * (map_path: an optional "SOURCE BONE" file) and build the rig's target
 * tgt with the identity joint map. */
int avatar_target_load(avatar_target *av, const rt_skeleton *src, const char *src_name,
		       const char *path, const char *map_path, const char *node_map_path,
		       rt_skeleton *tgt, int map[RT_MAX_JOINTS], rt_err *err);

/* What --print-map shows: the family, each bone and its source joint. */
void avatar_print_map(const avatar_target *av, const rt_skeleton *src, FILE *f);

/* The format of an output path: .vrma -> VRMA, otherwise BVH. */
avatar_format avatar_format_of(const char *path);

/* Frames of the avatar's skeleton from nf frames of the rig's target:
 * nf * a.skel.nchannels values, allocated. */
double *avatar_motion(const avatar_target *av, const double *tgt_motion, int nf);

/* Write the avatar motion (from avatar_motion) to f. Return 0 or -1. */
int avatar_write_bvh(const avatar_target *av, FILE *f, const double *motion, int nf,
		     double frame_time);
int avatar_write_vrma(const avatar_target *av, FILE *f, const double *motion, int nf,
		      double frame_time);

/* The floor: shift the avatar motion vertically by the one constant that
 * puts the avatar's lowest foot joint at its rest height, on average over
 * the frames where the source's lowest foot joint is on the source's
 * floor (within 1 cm of its lowest over the take). Returns the shift (m). */
double avatar_floor(const avatar_target *av, const rt_skeleton *src, const double *src_motion,
		    double *motion, int nf);

/* Avatar quality over the take (--report): the largest bone-length error
 * of the avatar motion against the avatar's rest (m), and the feet:
 * mean / max height of the lower foot above the avatar's floor (its rest
 * sole height) in frames where the source's lower foot is within tol of
 * the source floor. */
typedef struct avatar_quality {
	double bone_err_max;
	double foot_mean, foot_max; /* m, signed: < 0 under the floor */
	long foot_frames;
	/* frames in which an elbow or a knee of the avatar bends the other
	 * way from the source's (both bent at least 15 degrees, bend
	 * directions more than 120 degrees apart: the rig's hinge test) */
	long mirrored_frames;
} avatar_quality;
void avatar_measure(const avatar_target *av, const rt_skeleton *src, const double *src_motion,
		    const double *motion, int nf, avatar_quality *q);

#endif
