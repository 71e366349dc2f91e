/* retargetd core: avatars as targets — VRM 0.x / 1.0 and glTF humanoids.
 *
 * An avatar is a glTF 2.0 node tree whose humanoid bones are named: by the
 * VRM extension (VRM 0.x `extensions.VRM.humanoid.humanBones`, a list of
 * {bone, node}; VRM 1.0 `extensions.VRMC_vrm.humanoid.humanBones`, an
 * object keyed by bone name), or, for a plain glTF, by its node names
 * (the families rt_humanoid_guess knows). Bone names are VRM 1.0's
 * (VRM 0.x thumbs are renamed as VRM 1.0 does: Proximal -> Metacarpal,
 * Intermediate -> Proximal).
 *
 * The avatar's humanoid skeleton (rt_avatar.skel) has one joint per bone
 * present, named as the bone, in metres and glTF axes (Y up), parents
 * before children; each bone hangs from its nearest humanoid ancestor in
 * the node tree (non-humanoid nodes in between are folded in: the offset
 * is between the composed rest positions), and its rest pose is the
 * avatar's (a T-pose for VRM) with identity rest rotations: a local
 * rotation of this skeleton is a rotation relative to the avatar's rest.
 *
 * Retargeting onto an avatar (rt_avatar_rig): the source's own tree with
 * the avatar's proportions is the rig's target (so the method and the
 * rotation-transfer baseline run unchanged), and each solved frame of it
 * is turned into a frame of the avatar's skeleton by rt_avatar_pose.
 */
#ifndef RT_AVATAR_H
#define RT_AVATAR_H

#include "rt_gltf.h"
#include "rt_rig.h"

/* ------------------------------------------------------ humanoid bones */

#define RT_HB_COUNT 55
enum {
	RT_HB_HIPS = 0,
	RT_HB_SPINE,
	RT_HB_CHEST,
	RT_HB_UPPER_CHEST,
	RT_HB_NECK,
	RT_HB_HEAD,
	RT_HB_LEFT_EYE,
	RT_HB_RIGHT_EYE,
	RT_HB_JAW,
	RT_HB_LEFT_UPPER_LEG,
	RT_HB_LEFT_LOWER_LEG,
	RT_HB_LEFT_FOOT,
	RT_HB_LEFT_TOES,
	RT_HB_RIGHT_UPPER_LEG,
	RT_HB_RIGHT_LOWER_LEG,
	RT_HB_RIGHT_FOOT,
	RT_HB_RIGHT_TOES,
	RT_HB_LEFT_SHOULDER,
	RT_HB_LEFT_UPPER_ARM,
	RT_HB_LEFT_LOWER_ARM,
	RT_HB_LEFT_HAND,
	RT_HB_RIGHT_SHOULDER,
	RT_HB_RIGHT_UPPER_ARM,
	RT_HB_RIGHT_LOWER_ARM,
	RT_HB_RIGHT_HAND,
	RT_HB_FINGERS /* first finger bone: left thumb metacarpal .. right little distal */
};

/* VRM 1.0 name of bone b ("hips", "leftUpperArm", ...). */
const char *rt_hb_name(int b);
/* Bone of a VRM 1.0 name (case-insensitive, so Unity's "LeftUpperArm" too),
 * or -1. */
int rt_hb_find(const char *name);
/* 1 if VRM 1.0 requires bone b (hips, spine, head, the limbs down to the
 * hands and feet). */
int rt_hb_required(int b);

/* ----------------------------------------------------- source mapping */

typedef struct rt_humanoid_map {
	char family[32];	/* "cmu-mb", "cmu-3dsmax", "cmu-daz", "bandai",
				   "mixamo", "vroid", "vrm", or "map" */
	int joint[RT_HB_COUNT]; /* source joint of each bone, -1 */
} rt_humanoid_map;

/* Which joints of skeleton s are which humanoid bones, from their names
 * (the CMU families mb / 3dsMax / Daz, Bandai, Mixamo with any "ns:"
 * prefix, VRoid's J_Bip_*, VRM / Unity HumanBodyBones names). m, if not
 * NULL, overrides or completes the guess: pairs "SOURCE BONE" (BONE a VRM
 * bone name; SOURCE "-" drops the bone). Fails with RT_ERR_MISMATCH and a
 * message naming the required bones not found when the source cannot be
 * mapped. name names s in messages. */
int rt_humanoid_guess(const rt_skeleton *s, const rt_namemap *m, const char *name,
		      rt_humanoid_map *hm, rt_err *err);

/* The same over a list of n names (a glTF's node names). */
int rt_humanoid_guess_names(int n, const char *const *names, const rt_namemap *m,
			    const char *name, rt_humanoid_map *hm, rt_err *err);

/* --------------------------------------------------------------- avatar */

/* Surface points: the top of the head, the face (the front of the head,
 * at the height its most forward vertex is), the hand tips (the farthest
 * vertex of hand and fingers along the forearm). */
enum { RT_SURF_HEAD_TOP = 0, RT_SURF_FACE, RT_SURF_LEFT_HAND_TIP, RT_SURF_RIGHT_HAND_TIP,
       RT_SURF_COUNT };
/* Joint names the surface points get on the rig's skeletons ("headTop",
 * "face", "leftHandTip", "rightHandTip"). */
const char *rt_surf_name(int k);

typedef struct rt_avatar {
	char path[256];
	int vrm;		       /* 0: VRM 0.x, 1: VRM 1.0, -1: plain glTF */
	char family[32];	       /* plain glTF: the node-name family */
	int node[RT_HB_COUNT];	       /* glTF node of each bone, -1: absent */
	double rest[RT_HB_COUNT][3];   /* global rest position (m) */
	rt_skeleton skel;	       /* the humanoid skeleton (see above) */
	int bone_of[RT_MAX_JOINTS];    /* skel joint -> bone */
	int joint_of[RT_HB_COUNT];     /* bone -> skel joint, -1 */
	double height;		       /* rest height: feet to head top (m) */
	/* Surface points at rest (m): what contacts need and a skeleton
	 * does not know. From the mesh: the skinned vertices (skin JOINTS_0 /
	 * WEIGHTS_0, or a rigid mesh's node) of the head and of each hand
	 * with its fingers; where there are none, from the bones (surf_mesh
	 * 0). */
	double surf[RT_SURF_COUNT][3];
	int surf_mesh[RT_SURF_COUNT]; /* 1: measured on the mesh */
	int forward;		      /* +1: the avatar faces +Z, -1: -Z */
} rt_avatar;

/* Load the avatar of a .vrm / .glb / .gltf file. Errors (RT_ERR_PARSE,
 * RT_ERR_MISMATCH for missing required bones, ...) name the file and what
 * was wrong. */
int rt_avatar_load(const char *path, rt_avatar *a, rt_err *err);
int rt_avatar_from_gltf(const rt_gltf *g, rt_avatar *a, rt_err *err);
/* The same with a node map for a plain glTF: pairs "NODE BONE" (glTF node
 * names, VRM bone names; NODE "-" drops the bone) override or complete the
 * node-name guess. A VRM file with a node map is RT_ERR_INVALID. */
int rt_avatar_load_map(const char *path, const rt_namemap *node_map, rt_avatar *a, rt_err *err);
int rt_avatar_from_gltf_map(const rt_gltf *g, const rt_namemap *node_map, rt_avatar *a,
			    rt_err *err);

/* 1 if path names a file rt_avatar_load reads (.vrm, .glb, .gltf; case
 * does not matter). */
int rt_is_avatar_path(const char *path);

/* Load any supported target skeleton by extension: a BVH's HIERARCHY, or
 * an avatar's humanoid skeleton. */
int rt_target_load_skeleton(const char *path, rt_skeleton *s, rt_err *err);

/* ---------------------------------------------------------- avatar rig */

#define RT_AV_SEG_MAX 8

typedef struct rt_avatar_rig {
	/* The rig's target: the source's tree (names, channels) with the
	 * avatar's proportions, in metres. Where the source and the avatar
	 * share a bone chain (from one mapped joint to the next) the chain is
	 * the source's rest chain scaled to the avatar's length; a mapped
	 * joint whose source chain has length 0 where the avatar's has not
	 * (CMU's zero-length shoulder joints) is not driven (its bone follows
	 * its parent); chains beyond the last mapped joint (fingers, End
	 * Sites) are scaled like the chain before them. */
	rt_skeleton tgt;
	/* The rig's source: the source skeleton with the avatar's surface
	 * points (rt_avatar.surf) the source lacks appended as joints
	 * without channels (so a source frame is read as it is). The
	 * source's head End Site is its head top and the farthest End Site
	 * past a hand its hand tip: on tgt they are moved out (the head End
	 * Site, the hand's subtree scaled) to the avatar's head top and hand
	 * tips. Where the source has none (Bandai's End Sites are all zero)
	 * "headTop", "leftHandTip", "rightHandTip" joints are appended, with
	 * human proportions on the source (head top 0.25 of the leg, hand
	 * 0.75 of the forearm) and the avatar's points on tgt. "face" is
	 * always appended under a driven head: on the source where the
	 * avatar's face is relative to its head top. A hand that touches the
	 * source's face is so asked to touch the avatar's. */
	rt_skeleton src;
	int map[RT_MAX_JOINTS];	      /* identity: the rig's target-to-source map */
	int bone_of[RT_MAX_JOINTS];   /* source (= tgt) joint -> bone, -1 */
	/* per avatar skeleton joint i */
	int tjoint[RT_MAX_JOINTS];    /* tgt joint of i, -1: not mapped */
	double C[RT_MAX_JOINTS][4];   /* rest alignment: avatar rest -> tgt rest */
	int nseg[RT_MAX_JOINTS];
	int seg_t[RT_MAX_JOINTS][RT_AV_SEG_MAX];       /* tgt joint a segment ends at */
	double seg_v[RT_MAX_JOINTS][RT_AV_SEG_MAX][3]; /* its avatar rest vector */
	unsigned char seg_end[RT_MAX_JOINTS][RT_AV_SEG_MAX]; /* 1: at seg_t's End Site
								(a surface point) */
	/* A joint with a centre child and a left/right pair (the hips: the
	 * spine and the legs; the chest: the neck and the arms) is turned
	 * so that the centre segment points exactly where it should and the
	 * left-to-right line as close as it can: the avatar's hip joints may
	 * sit above its hips where a human's sit below, and a best fit over
	 * all three would tilt the torso (measured: 46 degrees on the VRM 1.0
	 * sample). Segment indices, -1: none (then the best rotation over all
	 * segments). */
	int seg_prim[RT_MAX_JOINTS], seg_left[RT_MAX_JOINTS], seg_right[RT_MAX_JOINTS];
	double scale;		      /* overall avatar / source size ratio */
	/* avatar / source leg length (thigh + shin, both legs; independent
	 * of either rest pose): what the root's trajectory is scaled by
	 * (rt_rig.leg_ratio) */
	double leg_ratio;
	double src_leg; /* the source's leg (thigh + shin), its units */
} rt_avatar_rig;

/* Build the rig's target and source from avatar a, source skeleton src
 * and the humanoid map hm of src (build the rig with
 * rt_rig_build(rig, &ar->src, &ar->tgt, ar->map, err)). Fails (RT_ERR_MISMATCH) when the mapped joints
 * do not hang from each other as the avatar's bones do. */
int rt_avatar_rig_build(const rt_avatar *a, const rt_skeleton *src, const rt_humanoid_map *hm,
			rt_avatar_rig *ar, rt_err *err);

/* A frame of the avatar's skeleton (a->skel.nchannels values) from a frame
 * of the rig's target (ar->tgt.nchannels values): each mapped bone turns
 * as its joint does (through the rest alignment C), aimed at where the
 * frame puts the next mapped bones; bones the source does not drive keep
 * their rest relative to their parent. Never allocates. */
void rt_avatar_pose(const rt_avatar_rig *ar, const rt_avatar *a, const double *tgt_frame,
		    double *av_frame);

#endif
