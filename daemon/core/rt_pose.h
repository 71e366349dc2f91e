/* retargetd core: from solved point positions to a pose of the target
 * skeleton — the parts the paper leaves open.
 *
 *  1. rt_pose_align: remove the rigid-motion ambiguity of the distance
 *     solution (rotation fitted to the source pose, never a reflection),
 *     repair a mirrored torso, and place the root on the source root
 *     trajectory scaled by the leg-length ratio.
 *  2. rt_pose_repair_limbs: repair limbs whose bend is mirrored relative to
 *     the source (the paper's stated failure on symmetric postures).
 *  3. rt_pose_rotations: local joint rotations on the target skeleton —
 *     bone swing from the solved positions, twist from limb planes, the
 *     twist of the root and of end effectors from the source — written as
 *     a BVH frame of the target. Forward kinematics of that frame gives
 *     exact bone lengths by construction.
 */
#ifndef RT_POSE_H
#define RT_POSE_H

#include "rt_rig.h"

/* Align solved points x (np) to source points p: x <- R (x - cx) + t with a
 * proper rotation R fitted to p, then translated so that the root point
 * lands on leg_ratio * p[root]. If the mirror image of x fits p clearly
 * better than x itself, x is mirrored first (a torso flip) and 1 is
 * returned; otherwise 0. ref (np points, or NULL): the pose the solve
 * started from, in the same frame; when given, x is mirrored only if its
 * mirror image, aligned, is also nearer ref than x aligned is. */
int rt_pose_align(const rt_rig *rig, const double (*p)[3], const double (*ref)[3],
		  double (*x)[3]);

/* 1 if hinge h bends in the opposite direction in x and in p (both bends
 * clearly non-straight). */
int rt_hinge_mirrored(const rt_rig *rig, int h, const double (*p)[3],
		      const double (*x)[3]);

/* Rotate the middle point of every mirrored hinge by pi about the line
 * through its neighbours. Returns the number of hinges repaired. */
int rt_pose_repair_limbs(const rt_rig *rig, const double (*p)[3],
			 double (*x)[3]);

/* Write the target frame (rig->tgt.nchannels values) whose forward
 * kinematics best follows points x. src_frame is the source frame (for the
 * source's local rotations, used for twist and for joints without a bone
 * to aim); it may be NULL when only positions are known (then the rest
 * orientation is used instead). src_pts are the source points. */
void rt_pose_rotations(const rt_rig *rig, const double *src_frame,
		       const double (*x)[3], double *tgt_frame);

/* The baseline of the paper: the source's local rotations copied onto the
 * target skeleton (channel orders converted), root placed as in
 * rt_pose_align. */
void rt_pose_transfer(const rt_rig *rig, const double *src_frame,
		      double *tgt_frame);

#endif
