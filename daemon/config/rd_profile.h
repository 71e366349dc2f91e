/* retargetd: profiles — what a stream is retargeted onto.
 *
 * A profile is loaded once (at start and on SIGHUP): its target BVH's
 * HIERARCHY, its joint-name map, its scale factors. Building a stream's
 * rig then pairs the skeleton the sender announced with that target, the
 * same way the retarget tool pairs a source file with its target
 * (rt_match_joints, rt_skel_scale_arg, rt_rig_build).
 *
 * Positions-only streams carry no End Sites (a sender announces joints),
 * so a target's End Sites are dropped before matching; the rest pose of
 * the announced skeleton picks the legs for root placement
 * (rt_rig_set_reference), where the offline tool averages over the take.
 */
#ifndef RD_PROFILE_H
#define RD_PROFILE_H

#include <stdint.h>

#include "rd_config.h"
#include "rt_rig.h"

typedef struct rd_profile {
	rd_profile_def def;
	int has_target;
	rt_skeleton tgt;   /* scaled, End Sites dropped (if has_target) */
	/* the target file's End Sites (scaled), for the TargetSkeleton a
	 * subscriber writes BVH from */
	unsigned char has_end[RT_MAX_JOINTS];
	double end_offset[RT_MAX_JOINTS][3];
	int has_map;
	rt_namemap map;
	uint64_t fingerprint; /* of everything above: equal means unchanged */
} rd_profile;

typedef struct rd_profiles {
	int n;
	rd_profile *p; /* n, allocated */
} rd_profiles;

/* Load every profile of c (target files, maps; scales of a target are
 * applied and checked here). On error *out is left empty. */
int rd_profiles_load(rd_profiles *out, const rd_config *c, rt_err *err);
void rd_profiles_free(rd_profiles *ps);
const rd_profile *rd_profiles_find(const rd_profiles *ps, const char *name);

/* Build the rig of a stream announced with skeleton src (already
 * converted to Y up) onto profile p. A target BVH is in the units and
 * axes of the streams it serves (PROTOCOL.md), so with up_z its offsets
 * are converted to Y up too. The target skeleton is rig->tgt. */
int rd_profile_rig(const rd_profile *p, const rt_skeleton *src, int up_z, const char *stream,
		   rt_rig *rig, rt_err *err);

/* Give skeleton s the channel layout PROTOCOL.md prescribes when a sender
 * does not announce its own: position channels on the root only, ZYX
 * rotation channels on every joint (CMU's layout). */
void rd_skel_layout(rt_skeleton *s);

/* Z up <-> Y up (PROTOCOL.md: a Z-up point (x, y, z) is (x, z, -y)). */
static inline void rd_to_yup(double v[3])
{
	double y = v[1];
	v[1] = v[2];
	v[2] = -y;
}
static inline void rd_from_yup(double v[3])
{
	double z = v[2];
	v[2] = v[1];
	v[1] = -z;
}
void rd_skel_to_yup(rt_skeleton *s);

#endif
