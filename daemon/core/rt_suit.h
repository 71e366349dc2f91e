/* retargetd core: sensor-suit layouts and a suit simulator.
 *
 * A layout is a set of body nodes (each on one joint of the wearer's
 * skeleton) and the pairs of nodes whose distance the suit measures, plus
 * optional room anchors whose ranges to every node are measured. The same
 * layout drives `retarget-send --distances` and `retarget --distances`,
 * which simulate a suit from captured motion: true distances from forward
 * kinematics, Gaussian noise, random dropouts.
 *
 * The default layout has 17 nodes: pelvis, chest, head, and on each side
 * the shoulder (upper-arm joint), elbow, wrist, hip, knee, ankle and toe,
 * found by name in the skeleton families of ../shared/mocap (CMU
 * MotionBuilder and 3ds Max, Daz, Bandai Namco: see rt_suit.c); every pair
 * of them is measured (136 pairs, UWB-style all-to-all ranging). A site the
 * skeleton does not have (Daz has no toe joint) is left out.
 */
#ifndef RT_SUIT_H
#define RT_SUIT_H

#include <stdint.h>

#include "rt_retarget.h"
#include "rt_skeleton.h"

#define RT_SUIT_MAX_NODES 64
#define RT_SUIT_MAX_PAIRS (RT_SUIT_MAX_NODES * (RT_SUIT_MAX_NODES - 1) / 2)
/* the most measurements one frame can carry: pairs + anchor ranges */
#define RT_SUIT_MAX_MEAS (RT_SUIT_MAX_PAIRS + RT_SUIT_MAX_NODES * RT_MAX_ANCHORS)

typedef struct rt_suit {
	int nnodes;
	int node_joint[RT_SUIT_MAX_NODES]; /* wearer joint of each node */
	int npairs;
	int pair[RT_SUIT_MAX_PAIRS][2]; /* node indices, [0] < [1] */
	int nanchors;
	double anchor[RT_MAX_ANCHORS][3]; /* wearer units, Y up */
} rt_suit;

/* Build a layout on the wearer skeleton from spec:
 *   "default"          the 17-node layout above, all pairs
 *   "A,B,C,..."        these joints (by name) as nodes, all pairs
 *   "@FILE"            a file: one node name per line ("Hips"), or one
 *                      measured pair per line ("LeftHand Head"); '#'
 *                      comments. With no pair line every pair of nodes is
 *                      measured; otherwise only the pairs listed (their
 *                      joints become nodes).
 * Errors (RT_ERR_PARSE / RT_ERR_LIMIT / RT_ERR_IO) name the joint or line.
 * No anchors (see rt_suit_anchors). */
int rt_suit_layout(rt_suit *s, const rt_skeleton *wearer, const char *spec,
		   rt_err *err);

/* Set the anchors from spec:
 *   "default"          4 anchors at the corners of a 6 m x 6 m room
 *                      centred on the origin, alternately 0.5 m and 2.5 m
 *                      high (not coplanar, as UWB anchors must be)
 *   "x,y,z;x,y,z;..."  positions in metres, Y up
 * units_per_m converts metres to the wearer's units (1 for metres, 100
 * for centimetres, 1/0.056444 for CMU units). */
int rt_suit_anchors(rt_suit *s, const char *spec, double units_per_m,
		    rt_err *err);

/* Node of the suit at joint j, or -1. */
int rt_suit_node_of(const rt_suit *s, int joint);

/* The simulator's random state (splitmix64 / xoshiro256**: reproducible
 * from a seed on every platform). */
typedef struct rt_suit_rng {
	uint64_t s[4];
	int have_spare;
	double spare;
} rt_suit_rng;

void rt_suit_rng_seed(rt_suit_rng *g, uint64_t seed);
double rt_suit_rng_uniform(rt_suit_rng *g);  /* [0, 1) */
double rt_suit_rng_gauss(rt_suit_rng *g);    /* N(0, 1) */

/* One frame of measurements from wearer joint positions pos (forward
 * kinematics, wearer units, Y up): every pair of the layout, then every
 * anchor-node range, each with N(0, sigma^2) noise added (clamped at 0) and
 * dropped with probability dropout. Writes at most cap entries to out and
 * returns how many (all with confidence 1). */
int rt_suit_measure(const rt_suit *s, const double (*pos)[3], double sigma,
		    double dropout, rt_suit_rng *g, rt_dist_meas *out, int cap);

#endif
