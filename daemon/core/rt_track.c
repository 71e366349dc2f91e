#include "rt_track.h"

#include <math.h>

void rt_track_start(rt_track *t, double z, double R, double v2)
{
	t->x = z;
	t->v = 0;
	t->p00 = R;
	t->p01 = 0;
	t->p11 = v2;
	t->on = 1;
}

double rt_track_step(rt_track *t, double dt, double q, int fresh, double z, double R)
{
	if (!(dt > 0))
		dt = 0;
	/* predict */
	const double q00 = q * dt * dt * dt / 3, q01 = q * dt * dt / 2, q11 = q * dt;
	t->x += t->v * dt;
	double p00 = t->p00 + dt * (2 * t->p01 + dt * t->p11) + q00;
	double p01 = t->p01 + dt * t->p11 + q01;
	double p11 = t->p11 + q11;
	double nis = 0;
	if (fresh) {
		double nu = z - t->x, S = p00 + R;
		nis = S > 0 ? nu * nu / S : 0;
		if (nis > RT_TRACK_GATE) {
			/* a move the model did not expect: as much more process
			 * noise (of the model's shape) as it takes for this
			 * innovation to be a normal one, S grown to nu^2 / GATE.
			 * (Scaling q by the excess only, a gentler rule, at a
			 * 3-sigma gate: the jitter ratio on CMU 13_29 5.4
			 * against 6.8, but the start of its jumping jacks 2.1 cm
			 * against 1.05.) */
			double boost = q00 > 0 ? (fmin(nis / RT_TRACK_GATE, RT_TRACK_MAX_BOOST) - 1) * S / q00 : 0;
			p00 += boost * q00;
			p01 += boost * q01;
			p11 += boost * q11;
			S = p00 + R;
		}
		if (S > 0) {
			double k0 = p00 / S, k1 = p01 / S;
			t->x += k0 * nu;
			t->v += k1 * nu;
			double n00 = (1 - k0) * p00, n01 = (1 - k0) * p01, n11 = p11 - k1 * p01;
			p00 = n00;
			p01 = n01;
			p11 = n11;
		}
	}
	t->p00 = p00;
	t->p01 = p01;
	t->p11 = p11;
	return nis;
}

double rt_track_select(double *a, int n, int k)
{
	int lo = 0, hi = n - 1;
	while (lo < hi) {
		/* median of three as the pivot */
		int mid = lo + (hi - lo) / 2;
		double x = a[lo], y = a[mid], w = a[hi];
		double piv = x < y ? (y < w ? y : (x < w ? w : x)) : (x < w ? x : (y < w ? w : y));
		int i = lo, j = hi;
		while (i <= j) {
			while (a[i] < piv)
				i++;
			while (a[j] > piv)
				j--;
			if (i <= j) {
				double t = a[i];
				a[i] = a[j];
				a[j] = t;
				i++;
				j--;
			}
		}
		if (k <= j)
			hi = j;
		else if (k >= i)
			lo = i;
		else
			return a[k];
	}
	return a[k];
}
