/* retargetd core: skeletons (a BVH HIERARCHY) and forward kinematics.
 *
 * A skeleton is a tree of joints in BVH order (parents before children).
 * Each joint has an offset from its parent, a channel layout (3 or 6
 * channels, any order) and at most one End Site. Everything is in the units
 * of the file it came from; the caller converts at the edge.
 */
#ifndef RT_SKELETON_H
#define RT_SKELETON_H

#include "rt_error.h"

#define RT_MAX_JOINTS 128		     /* ROOT + JOINT entries */
#define RT_MAX_POINTS (2 * RT_MAX_JOINTS) /* joints + End Sites */
#define RT_NAME_LEN 64

typedef enum rt_channel {
	RT_CH_XPOS = 0,
	RT_CH_YPOS = 1,
	RT_CH_ZPOS = 2,
	RT_CH_XROT = 3,
	RT_CH_YROT = 4,
	RT_CH_ZROT = 5,
} rt_channel;

typedef struct rt_joint {
	char name[RT_NAME_LEN];
	int parent;	       /* index of the parent joint, -1 for the root */
	double offset[3];      /* OFFSET, parent frame */
	int nchan;	       /* 0, 3 or 6 (any count 0..6 is accepted) */
	unsigned char chan[6]; /* rt_channel, in file order */
	int chan_base;	       /* index of the first channel in a frame */
	int has_end;	       /* 1 if the joint has an End Site */
	double end_offset[3];  /* its OFFSET */
} rt_joint;

typedef struct rt_skeleton {
	int njoints;
	int nchannels; /* sum of nchan */
	rt_joint joints[RT_MAX_JOINTS];
} rt_skeleton;

/* Index of the joint called name, or -1. */
int rt_skel_find(const rt_skeleton *s, const char *name);

/* 1 if joint j has at least one position channel. */
int rt_joint_has_pos(const rt_joint *j);

/* Local transform of joint j for one frame of channel values:
 * translation t (position channels replace the offset, axis by axis) and
 * rotation q (unit quaternion w,x,y,z; channels applied in file order,
 * intrinsic: "Zrotation Yrotation Xrotation" is Rz·Ry·Rx). */
void rt_joint_local(const rt_joint *j, const double *frame, double t[3],
		    double q[4]);

/* Forward kinematics of one frame. pos[j] is the global position of joint j,
 * rot[j] its global rotation (quaternion w,x,y,z); end[j] the global position
 * of its End Site (or of the joint when it has none). Any output may be
 * NULL. */
void rt_skel_fk(const rt_skeleton *s, const double *frame, double (*pos)[3],
		double (*rot)[4], double (*end)[3]);

/* Encode local rotation q (w,x,y,z) of joint j as Euler angles in degrees, in
 * the joint's own channel order, into frame[j.chan_base + k] for each
 * rotation channel k. Position channels are left untouched. */
void rt_joint_set_rotation(const rt_joint *j, const double q[4],
			   double *frame);

#endif
