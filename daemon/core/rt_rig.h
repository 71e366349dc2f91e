/* retargetd core: a rig is a pair of skeletons, source and target, with
 * everything about the pair that does not change from frame to frame:
 * the joint correspondence, the EDM points, chain lengths tau (paper eq. 2),
 * the weights omega (eq. 6), and the limb hinges used for flip repair.
 *
 * Points. The EDM is taken over *points*, not joints: every joint whose
 * bone (offset from its parent) has non-zero length on the target, the
 * root, and every End Site with a non-zero offset (head top, toe tips). A
 * joint with a zero-length bone (CMU's LHipJoint, LeftShoulder, ...) sits
 * exactly on its parent in every frame, so it is merged into its parent's
 * point: a pair of coincident joints has tau = 0 and no normalised
 * distance, and keeping it would only add zero rows to the problem. This is
 * what makes tau = 0 impossible by construction rather than a special case
 * in the solver.
 *
 * A dummy root (a static ROOT whose only child carries position channels,
 * like the Bandai files' joint_Root -> Hips) is not a point: its child is
 * the effective root.
 */
#ifndef RT_RIG_H
#define RT_RIG_H

#include "rt_skeleton.h"

/* Joint-name map: pairs (source name, target name). */
#define RT_MAP_MAX RT_MAX_JOINTS
typedef struct rt_namemap {
	int n;
	char src[RT_MAP_MAX][RT_NAME_LEN];
	char tgt[RT_MAP_MAX][RT_NAME_LEN];
} rt_namemap;

/* Read a map file: one "SOURCE TARGET" pair per line (whitespace or '='
 * between), '#' starts a comment, blank lines ignored. */
int rt_namemap_load(const char *path, rt_namemap *m, rt_err *err);

/* Multiply the length of every bone leaving each joint whose name matches
 * the glob pattern (fnmatch) by factor: the offsets of its child joints and
 * of its End Site. Position channels of those children are handled by the
 * rig (they are replaced by the target offset on output). Returns the
 * number of joints matched (>= 1) or RT_ERR_INVALID (no match, factor not
 * finite or <= 0). */
int rt_skel_scale(rt_skeleton *s, const char *pattern, double factor,
		  rt_err *err);

/* Parse "NAME=F" and apply it (as rt_skel_scale). */
int rt_skel_scale_arg(rt_skeleton *s, const char *arg, rt_err *err);

/* Build the target-to-source joint map. With m == NULL joints are matched
 * by name; otherwise each target joint name is looked up through m (joints
 * not in m fall back to their own name). The two trees must have the same
 * shape: every target joint maps to a distinct source joint and its parent
 * maps to that joint's parent. tgt_name names the target in messages. */
int rt_match_joints(const rt_skeleton *src, const rt_skeleton *tgt,
		    const rt_namemap *m, const char *tgt_name,
		    int map[RT_MAX_JOINTS], rt_err *err);

typedef struct rt_rig {
	rt_skeleton src;
	rt_skeleton tgt;
	int map[RT_MAX_JOINTS]; /* target joint -> source joint */
	int dummy_root;		/* 1 if joint 0 is a dummy root */
	int root;		/* effective root joint (0 or 1) */

	/* Points, in tree order (a point's parent comes before it). */
	int np;
	int pt_joint[RT_MAX_POINTS];  /* target joint the point belongs to */
	int pt_end[RT_MAX_POINTS];    /* 1: the point is that joint's End Site */
	int pt_parent[RT_MAX_POINTS]; /* parent point, -1 for the root point */
	int pt_nchild[RT_MAX_POINTS];
	int joint_pt[RT_MAX_JOINTS];  /* point a joint sits at, -1: dummy root */
	double pt_len_tgt[RT_MAX_POINTS]; /* target length of the edge to parent */
	double pt_len_src[RT_MAX_POINTS]; /* source rest length of that edge */

	/* Pairs u < v in rt_pair_index order (npairs = np (np-1) / 2). The
	 * per-frame target distance of pair k is
	 *   d_k = ratio[k] * |p_u - p_v| + fixed[k]
	 * where ratio = tau_tgt / tau_src (eq. 4); fixed is used only for a
	 * bone whose source length is zero (then ratio = 0). */
	int npairs;
	int pmax;	   /* |Pmax|: points on the longest chain */
	float *tau_src;	   /* eq. 2 on the source */
	float *tau_tgt;	   /* eq. 2 on the target */
	double *ratio;
	double *fixed;
	double *omega;	   /* eq. 6, as in the paper (used by the metrics) */
	double *w;	   /* solver weights: omega with bones boosted */
	unsigned char *path_pts; /* |Puv|, points on the tree path */

	double bone_weight; /* the boost applied to bone pairs (see rt_rig.c) */

	/* Limb hinges: (a, b, c) with a the parent point of b and c b's only
	 * child point, both bones at least 5% of the longest chain. Used to
	 * detect and repair mirrored limb bends. */
	int nhinges;
	int hinge[RT_MAX_POINTS][3];
	/* The elbows and knees among them (indices into hinge): on each
	 * unbranched chain that leaves a branching point beside a sibling
	 * chain of as many points (the two legs, the two arms; not the spine
	 * or the neck), the hinge with the longest shorter bone whose upper
	 * point is not the branching point itself (a hip or a clavicle). */
	int nlimbs;
	int limb[RT_MAX_POINTS];

	/* Root placement: source root trajectory times leg_ratio
	 * (target / source leg length). Set by rt_rig_set_reference. */
	double leg_ratio;
	int leg_leaf[2];
	double height_tgt; /* rough body size (sum of the longest chain), for
			      tolerances */
} rt_rig;

/* Build the rig. tgt must already carry any --scale factors; map is the
 * target-to-source joint map from rt_match_joints. Allocates the pair
 * arrays (free with rt_rig_free). */
int rt_rig_build(rt_rig *rig, const rt_skeleton *src, const rt_skeleton *tgt,
		 const int map[RT_MAX_JOINTS], rt_err *err);
void rt_rig_free(rt_rig *rig);

/* Source point positions for one frame, from source FK results (joint
 * positions and End Site positions, indexed by source joint). */
void rt_rig_src_points(const rt_rig *rig, const double (*pos)[3],
		       const double (*end)[3], double (*p)[3]);
/* Target point positions from target FK results. */
void rt_rig_tgt_points(const rt_rig *rig, const double (*pos)[3],
		       const double (*end)[3], double (*p)[3]);

/* Choose the legs (the two lowest leaf points in a reference source pose,
 * up axis Y) and set leg_ratio. Without a call leg_ratio is the ratio of
 * the longest chains. */
void rt_rig_set_reference(rt_rig *rig, const double (*src_pts)[3]);

/* Per-frame target distances from source points (eqs. 1, 3, 4). */
void rt_rig_target_distances(const rt_rig *rig, const double (*p)[3],
			     double *d);

#endif
