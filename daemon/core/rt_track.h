/* retargetd core, internal: scalar constant-velocity Kalman tracks (one per
 * measured distance of a sensor suit) and a robust estimate of the
 * measurement noise (rt_dist.c).
 *
 * A track's state is a value and its rate of change, [x, v], with the
 * covariance P. The motion model is white-noise acceleration of intensity
 * q (units^2 / s^3): over dt, x += v dt and P grows by
 * q [dt^3/3, dt^2/2; dt^2/2, dt]. A measurement z of variance R updates it
 * as usual. The filter adapts to speed by its innovations: when the
 * normalised innovation squared nu^2 / S of a measurement exceeds
 * RT_TRACK_GATE (a fast move the model's q did not expect), the step's
 * process noise is scaled up until it is not (S grown to nu^2 / GATE)
 * before the update, so the
 * track follows a fast move at once instead of lagging behind it; at rest
 * the innovations are noise and q stays as it is (the filter keeps its
 * full smoothing).
 *
 * A constant-velocity filter has no lag on a constant-rate change (its
 * steady-state error on a ramp is zero): its delay is on accelerations
 * only, which the adaptation above shortens. */
#ifndef RT_TRACK_H
#define RT_TRACK_H

#include <stdint.h>

/* A normalised innovation squared above this (in units of S: 5 sigma)
 * counts as a move the process noise did not expect; noise alone gets
 * there once in 1.7 million samples. Measured against 9 (3 sigma, once
 * in 370: 136 tracks at 120 Hz follow a noise sample fully every few
 * frames): jitter ratio 6.0 against 6.8 on CMU 13_29 (5 mm noise), mean
 * joint error 0.79 against 0.77 cm, 1.29 against 1.05 cm on its bundled
 * cut. */
#define RT_TRACK_GATE 25.0
/* and scales the step's process noise by at most this */
#define RT_TRACK_MAX_BOOST 1e4

typedef struct rt_track {
	double x, v;	     /* value, rate (units / s) */
	double p00, p01, p11; /* covariance */
	double z1, z2;	     /* the last two raw measurements (noise estimate) */
	int nz;		     /* consecutive solves with a fresh measurement */
	int on;		     /* 0: no state (never measured, or dropped out) */
} rt_track;

/* Start a track at z (variance R), rate 0 with variance v2. */
void rt_track_start(rt_track *t, double z, double R, double v2);
/* Predict over dt seconds (q: process noise intensity); with fresh set,
 * update with z (variance R). Returns the normalised innovation squared
 * (0 without a measurement). */
double rt_track_step(rt_track *t, double dt, double q, int fresh, double z, double R);

/* The k-th smallest of a[0..n) (0-based; a is reordered). Quickselect,
 * O(n) expected, no allocation. */
double rt_track_select(double *a, int n, int k);

#endif
