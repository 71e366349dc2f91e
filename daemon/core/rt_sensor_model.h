/* retargetd core: sensor noise models for the suit simulator (rt_suit.h).
 *
 * gauss  every measurement gets N(0, sigma^2) noise and is dropped with
 *        probability dropout, independently (rt_suit_measure, as before).
 * uwb    UWB-like two-way ranging:
 *        - line-of-sight noise: each link (a pair of nodes, or a node and
 *          an anchor) has its own standard deviation, drawn once in
 *          [1, 3] cm (antennas and their orientation on the body differ);
 *        - the body blocks the line of sight: the segment between the two
 *          ends is tested against capsules around the wearer's bones in
 *          the true pose (torso 10 cm, head 9 cm, limbs 5 cm radius; the
 *          bones the link's own nodes sit on, and capsules a node is
 *          inside, are left out); a blocked link measures the path around
 *          the body: longer by (pi - 2) / 2 of the chord it cuts through
 *          each capsule (half the circumference instead of a diameter),
 *          with twice the noise;
 *        - dropouts come in bursts: each node follows a Gilbert-Elliott
 *          chain (good / bad, a limb covering it): bursts of 250 ms on
 *          average, 5% of the time, during which the node's links are
 *          all lost; a blocked link is also lost with
 *          probability 0.2; in the good state links are lost with
 *          probability dropout, independently.
 * Both are deterministic from the seed: every random number is drawn on
 * every frame whatever was dropped. */
#ifndef RT_SENSOR_MODEL_H
#define RT_SENSOR_MODEL_H

#include <stdint.h>

#include "rt_suit.h"

typedef enum rt_noise_kind {
	RT_NOISE_GAUSS = 0,
	RT_NOISE_UWB = 1,
} rt_noise_kind;

typedef struct rt_noise_spec {
	rt_noise_kind kind;
	double sigma;	    /* gauss: standard deviation, wearer units */
	double dropout;	    /* independent loss probability */
	double units_per_m; /* wearer units per metre (uwb's figures) */
	double frame_time;  /* seconds per frame (uwb's bursts) */
	uint64_t seed;
} rt_noise_spec;

#define RT_SENSOR_MAX_LINKS (RT_SUIT_MAX_PAIRS + RT_SUIT_MAX_NODES * RT_MAX_ANCHORS)

typedef struct rt_sensor {
	rt_noise_spec spec;
	rt_suit_rng g;
	double link_sigma[RT_SENSOR_MAX_LINKS]; /* uwb, wearer units */
	unsigned char node_bad[RT_SUIT_MAX_NODES];
	double p_gb, p_bg; /* per frame */
	int ncaps;
	int cap[RT_MAX_JOINTS][2]; /* wearer joints of the bone */
	double cap_r[RT_MAX_JOINTS];
	long blocked, lost_burst; /* counts, for reports */
} rt_sensor;

/* Parse "gauss" / "uwb" (RT_ERR_PARSE otherwise). */
int rt_noise_kind_parse(const char *s, rt_noise_kind *k, rt_err *err);
const char *rt_noise_kind_name(rt_noise_kind k);

/* Set up the model for this suit on this wearer skeleton. Setup only. */
int rt_sensor_init(rt_sensor *m, const rt_suit *suit, const rt_skeleton *wearer,
		   const rt_noise_spec *spec, rt_err *err);

/* One frame's measurements from the true wearer joint positions pos (FK,
 * wearer units, Y up), as rt_suit_measure. No allocation. */
int rt_sensor_measure(rt_sensor *m, const rt_suit *suit, const double (*pos)[3],
		      rt_dist_meas *out, int cap);

#endif
