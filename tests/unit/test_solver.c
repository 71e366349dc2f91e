/* Unit tests for the distance-geometry solver (rt_solver.h). */
#include <math.h>
#include <setjmp.h>
#include <stdarg.h>
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include <cmocka.h>

#include "rt_solver.h"

#define NMAX 40
#define PMAX (NMAX * (NMAX - 1) / 2)

/* splitmix64: deterministic across platforms. */
static uint64_t rng_state;
static void rng_seed(uint64_t s)
{
	rng_state = s;
}
static uint64_t rng_next(void)
{
	uint64_t z = (rng_state += 0x9e3779b97f4a7c15ull);
	z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
	z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
	return z ^ (z >> 31);
}
/* uniform in [a, b) */
static double urand(double a, double b)
{
	return a + (b - a) * (double)(rng_next() >> 11) * 0x1.0p-53;
}

static void rand_pose(int n, double (*x)[3], double half)
{
	for (int u = 0; u < n; u++)
		for (int i = 0; i < 3; i++)
			x[u][i] = urand(-half, half);
}

static double dist(const double a[3], const double b[3])
{
	double e0 = a[0] - b[0], e1 = a[1] - b[1], e2 = a[2] - b[2];
	return sqrt(e0 * e0 + e1 * e1 + e2 * e2);
}

static void pose_edm(int n, const double (*x)[3], double *d)
{
	for (int u = 0; u < n; u++)
		for (int v = u + 1; v < n; v++)
			d[rt_pair_index(n, u, v)] = dist(x[u], x[v]);
}

static void fill(int count, double *a, double value)
{
	for (int k = 0; k < count; k++)
		a[k] = value;
}

/* Largest weighted degree, computed independently of the solver. */
static double max_row_sum(int n, const double *w)
{
	double m = 0;
	for (int u = 0; u < n; u++) {
		double s = 0;
		for (int v = 0; v < n; v++)
			if (v != u)
				s += w[rt_pair_index(n, u < v ? u : v, u < v ? v : u)];
		if (s > m)
			m = s;
	}
	return m;
}

static int all_finite(int n, const double (*x)[3])
{
	for (int u = 0; u < n; u++)
		for (int i = 0; i < 3; i++)
			if (!isfinite(x[u][i]))
				return 0;
	return 1;
}

#define CX(x) ((const double(*)[3])(x))

/* Solve once with a fresh solver. */
static int solve_fresh(int n, const double *w, const double *d, double (*x)[3], int iters,
                       double gtol, int64_t deadline, rt_solve_info *info)
{
	rt_solver s;
	rt_err err;
	int rc = rt_solver_init(&s, n, w, &err);
	assert_int_equal(rc, 0);
	rc = rt_solver_solve(&s, d, x, iters, gtol, deadline, info);
	rt_solver_free(&s);
	return rc;
}

/* (8) rt_pair_index enumerates 0..npairs-1 in upper-triangle row order. */
static void test_pair_index_order(void **state)
{
	(void)state;
	for (int n = 2; n <= NMAX; n++) {
		int k = 0;
		for (int u = 0; u < n; u++)
			for (int v = u + 1; v < n; v++)
				assert_int_equal(rt_pair_index(n, u, v), k++);
		assert_int_equal(k, rt_npairs(n));
	}
}

/* (1) rt_stress gradient against central differences. */
static void test_stress_gradient_fd(void **state)
{
	(void)state;
	static double x[NMAX][3], g[NMAX][3], w[PMAX], d[PMAX];
	rng_seed(11);
	for (int trial = 0; trial < 8; trial++) {
		int n = 3 + trial * 4; /* 3 .. 31 */
		int np = rt_npairs(n);
		rand_pose(n, x, 1.0);
		for (int k = 0; k < np; k++) {
			w[k] = k % 7 == 0 ? 0 : urand(0.1, 2.0);
			d[k] = urand(0.0, 2.5);
		}
		double f = rt_stress(n, w, d, CX(x), g);
		assert_true(isfinite(f) && f > 0);
		double gmax = 0, emax = 0;
		const double h = 1e-5;
		for (int u = 0; u < n; u++) {
			for (int i = 0; i < 3; i++) {
				double x0 = x[u][i];
				x[u][i] = x0 + h;
				double fp = rt_stress(n, w, d, CX(x), NULL);
				x[u][i] = x0 - h;
				double fm = rt_stress(n, w, d, CX(x), NULL);
				x[u][i] = x0;
				double fd = (fp - fm) / (2 * h);
				if (fabs(fd - g[u][i]) > emax)
					emax = fabs(fd - g[u][i]);
				if (fabs(g[u][i]) > gmax)
					gmax = fabs(g[u][i]);
			}
		}
		assert_true(gmax > 0);
		if (emax > 1e-6 * gmax)
			fail_msg("n=%d: gradient error %g vs |g| %g", n, emax, gmax);
	}
}

/* (1) max_iters = 0: the solver's own stress is rt_stress's, X is kept. */
static void test_solve_zero_iters(void **state)
{
	(void)state;
	static double x[NMAX][3], x0[NMAX][3], w[PMAX], d[PMAX];
	rng_seed(12);
	for (int n = 2; n <= 31; n += 29 / 4) {
		int np = rt_npairs(n);
		rand_pose(n, x, 1.0);
		memcpy(x0, x, sizeof x);
		for (int k = 0; k < np; k++) {
			w[k] = urand(0.0, 2.0);
			d[k] = urand(0.1, 2.0);
		}
		double f = rt_stress(n, w, d, CX(x), NULL);
		rt_solve_info info;
		assert_int_equal(solve_fresh(n, w, d, x, 0, 0, 0, &info), 0);
		assert_int_equal(info.iterations, 0);
		assert_int_equal(info.evaluations, 1);
		assert_int_equal(info.converged, 0);
		assert_int_equal(info.deadline_hit, 0);
		assert_true(fabs(info.stress - f) <= 1e-12 * f);
		assert_memory_equal(x, x0, sizeof x);
	}
}

/* (1) The solver's fused gradient equals rt_stress's: the first step of a
 * fresh solver is the safe step x - g / (4 wscale) (always accepted, see
 * rt_solver.c), so one iteration exposes the whole gradient. */
static void test_solve_first_step_gradient(void **state)
{
	(void)state;
	static double x[NMAX][3], x0[NMAX][3], g[NMAX][3], w[PMAX], d[PMAX];
	rng_seed(13);
	for (int trial = 0; trial < 6; trial++) {
		int n = 4 + trial * 5; /* 4 .. 29 */
		int np = rt_npairs(n);
		rand_pose(n, x, 1.0);
		memcpy(x0, x, sizeof x);
		for (int k = 0; k < np; k++) {
			w[k] = k % 5 == 1 ? 0 : urand(0.1, 2.0);
			d[k] = urand(0.1, 2.5);
		}
		double f0 = rt_stress(n, w, d, CX(x), g);
		double W = max_row_sum(n, w);

		rt_solver s;
		assert_int_equal(rt_solver_init(&s, n, w, NULL), 0);
		assert_true(fabs(s.wscale - W) <= 1e-12 * W);
		rt_solve_info info;
		assert_int_equal(rt_solver_solve(&s, d, x, 1, 0, 0, &info), 0);
		rt_solver_free(&s);
		assert_int_equal(info.iterations, 1);
		assert_int_equal(info.evaluations, 2);
		assert_true(info.stress < f0);

		double scale = 0, err = 0;
		for (int u = 0; u < n; u++)
			for (int i = 0; i < 3; i++) {
				double step = g[u][i] / (4 * W);
				double e = fabs(x[u][i] - (x0[u][i] - step));
				if (e > err)
					err = e;
				if (fabs(step) > scale)
					scale = fabs(step);
			}
		if (err > 1e-10 * scale)
			fail_msg("n=%d: first step off by %g (step %g)", n, err, scale);
		double f1 = rt_stress(n, w, d, CX(x), NULL);
		assert_true(fabs(info.stress - f1) <= 1e-12 * f1);
	}
}

/* The stop test is max_u |grad_u| <= gtol * wscale * dscale. */
static void test_stop_test(void **state)
{
	(void)state;
	static double x[NMAX][3], g[NMAX][3], w[PMAX], d[PMAX];
	const int n = 17, np = rt_npairs(n);
	rng_seed(14);
	rand_pose(n, x, 1.0);
	double dmax = 0;
	for (int k = 0; k < np; k++) {
		w[k] = urand(0.1, 2.0);
		d[k] = urand(0.1, 2.0);
		if (d[k] > dmax)
			dmax = d[k];
	}
	rt_stress(n, w, d, CX(x), g);
	double gmax = 0;
	for (int u = 0; u < n; u++) {
		double a = sqrt(g[u][0] * g[u][0] + g[u][1] * g[u][1] + g[u][2] * g[u][2]);
		if (a > gmax)
			gmax = a;
	}
	double gtol = gmax / (max_row_sum(n, w) * dmax);
	rt_solve_info info;
	assert_int_equal(solve_fresh(n, w, d, x, 0, gtol * (1 + 1e-9), 0, &info), 0);
	assert_int_equal(info.converged, 1);
	assert_int_equal(solve_fresh(n, w, d, x, 0, gtol * (1 - 1e-9), 0, &info), 0);
	assert_int_equal(info.converged, 0);
	/* converged at the start: no iteration even if allowed */
	assert_int_equal(solve_fresh(n, w, d, x, 100, gtol * 2, 0, &info), 0);
	assert_int_equal(info.converged, 1);
	assert_int_equal(info.iterations, 0);
}

/* The line search follows its documented rule: with a much too long
 * spectral step (s.lambda is kept across calls, so a caller can leave one
 * behind) the first iteration must backtrack from t = 1 by safeguarded
 * quadratic interpolation, t <- clamp(-gd t^2 / (2 (f(t) - f - t gd)),
 * [0.1 t, 0.5 t]), until f(t) <= f + 1e-4 t gd (C_0 = f_0). Replayed here
 * with rt_stress, so the stress-only trial kernel is checked too. */
static void test_line_search_replay(void **state)
{
	(void)state;
	static double x0[NMAX][3], x[NMAX][3], xt[NMAX][3], g[NMAX][3], w[PMAX], d[PMAX];
	for (int trial = 0; trial < 6; trial++) {
		const int n = 5 + 5 * trial, np = rt_npairs(n); /* 5 .. 30 */
		rng_seed(90 + trial);
		rand_pose(n, x0, 1.0);
		for (int k = 0; k < np; k++) {
			w[k] = urand(0.1, 2.0);
			d[k] = urand(0.1, 2.0);
		}
		const double f0 = rt_stress(n, w, d, CX(x0), g);
		double gg = 0;
		for (int u = 0; u < n; u++)
			for (int i = 0; i < 3; i++)
				gg += g[u][i] * g[u][i];

		rt_solver s;
		assert_int_equal(rt_solver_init(&s, n, w, NULL), 0);
		const double lambda = (10.0 + 20 * trial) / s.wscale;
		s.lambda = lambda;

		/* the replay */
		const double gd = -lambda * gg;
		double t = 1, ft = 0;
		int trials = 0;
		for (;;) {
			for (int u = 0; u < n; u++)
				for (int i = 0; i < 3; i++)
					xt[u][i] = x0[u][i] + (-t * lambda) * g[u][i];
			ft = rt_stress(n, w, d, CX(xt), NULL);
			trials++;
			if (ft <= f0 + 1e-4 * t * gd)
				break;
			double tq = -gd * t * t / (2 * (ft - f0 - t * gd));
			tq = tq < 0.1 * t ? 0.1 * t : tq > 0.5 * t ? 0.5 * t : tq;
			t = tq;
			assert_true(trials < 20);
		}
		assert_true(trials > 1); /* it did backtrack */

		rt_solve_info info;
		memcpy(x, x0, sizeof x);
		assert_int_equal(rt_solver_solve(&s, d, x, 1, 0, 0, &info), 0);
		rt_solver_free(&s);
		assert_int_equal(info.iterations, 1);
		/* trials, plus the gradient at the accepted point */
		assert_int_equal(info.evaluations, 1 + trials + 1);
		double err = 0, scale = 0;
		for (int u = 0; u < n; u++)
			for (int i = 0; i < 3; i++) {
				err = fmax(err, fabs(x[u][i] - xt[u][i]));
				scale = fmax(scale, fabs(x0[u][i] - xt[u][i]));
			}
		if (err > 1e-9 * scale)
			fail_msg("n=%d: accepted point off by %g (step %g)", n, err, scale);
		assert_true(fabs(info.stress - ft) <= 1e-12 * ft);
	}
}

/* (2) An exact EDM is recovered from a perturbed start. */
static void recover_edm(int n, uint64_t seed)
{
	static double p[NMAX][3], x[NMAX][3], w[PMAX], d[PMAX];
	const int np = rt_npairs(n);
	rng_seed(seed);
	rand_pose(n, p, 1.0);
	pose_edm(n, CX(p), d);
	fill(np, w, 1.0);

	/* spread: RMS distance to the centroid */
	double c[3] = {0, 0, 0}, spread = 0;
	for (int u = 0; u < n; u++)
		for (int i = 0; i < 3; i++)
			c[i] += p[u][i] / n;
	for (int u = 0; u < n; u++)
		for (int i = 0; i < 3; i++)
			spread += (p[u][i] - c[i]) * (p[u][i] - c[i]) / n;
	spread = sqrt(spread);
	for (int u = 0; u < n; u++)
		for (int i = 0; i < 3; i++)
			x[u][i] = p[u][i] + urand(-0.15, 0.15) * spread;

	double f0 = rt_stress(n, w, d, CX(x), NULL), dd = 0;
	for (int k = 0; k < np; k++)
		dd += d[k] * d[k];
	assert_true(f0 > 1e-4 * dd); /* the start is really off */

	rt_solve_info info;
	assert_int_equal(solve_fresh(n, w, d, x, 1000, 1e-10, 0, &info), 0);
	assert_int_equal(info.converged, 1);
	/* spectral steps: far fewer iterations than fixed-step descent */
	assert_in_range(info.iterations, 1, 150);
	assert_true(info.stress <= 1e-14 * dd);
	for (int u = 0; u < n; u++)
		for (int v = u + 1; v < n; v++) {
			double r = dist(x[u], x[v]);
			double t = d[rt_pair_index(n, u, v)];
			if (fabs(r - t) > 1e-6 * t)
				fail_msg("n=%d pair (%d,%d): %.12g vs %.12g", n, u, v, r, t);
		}
}

static void test_recover_edm_20(void **state)
{
	(void)state;
	recover_edm(20, 21);
}

static void test_recover_edm_31(void **state)
{
	(void)state;
	recover_edm(31, 22);
}

/* (3) The returned X never has more stress than the start, and it is the
 * best iterate: run from the same start with a growing iteration budget,
 * the returned stress can only go down, although the nonmonotone search
 * lets the iterates go up. Warm-started frames keep it too. */
static void test_stress_never_increases(void **state)
{
	(void)state;
	static double x0[NMAX][3], x[NMAX][3], w[PMAX], d[PMAX];
	for (int trial = 0; trial < 4; trial++) {
		const int n = 12 + 6 * trial, np = rt_npairs(n);
		rng_seed(30 + trial);
		rand_pose(n, x0, 1.0);
		for (int k = 0; k < np; k++) {
			w[k] = urand(0.0, 1.0) < 0.2 ? 0 : urand(0.05, 3.0);
			d[k] = urand(0.05, 2.5); /* not an EDM */
		}
		double f0 = rt_stress(n, w, d, CX(x0), NULL), prev = f0;
		for (int iters = 0; iters <= 80; iters++) {
			memcpy(x, x0, sizeof x);
			rt_solve_info info;
			assert_int_equal(solve_fresh(n, w, d, x, iters, 0, 0, &info), 0);
			double f = rt_stress(n, w, d, CX(x), NULL);
			assert_true(fabs(info.stress - f) <= 1e-12 * f);
			if (f > prev * (1 + 1e-13))
				fail_msg("n=%d, %d iterations: stress %.17g > "
				         "%.17g",
				         n, iters, f, prev);
			prev = f;
		}
		assert_true(prev < f0);

		/* frames: same solver, targets drifting, warm starts */
		rt_solver s;
		assert_int_equal(rt_solver_init(&s, n, w, NULL), 0);
		memcpy(x, x0, sizeof x);
		for (int frame = 0; frame < 30; frame++) {
			for (int k = 0; k < np; k++)
				d[k] *= urand(0.97, 1.03);
			double fs = rt_stress(n, w, d, CX(x), NULL);
			rt_solve_info info;
			assert_int_equal(rt_solver_solve(&s, d, x, 20, 1e-9, 0, &info), 0);
			double f = rt_stress(n, w, d, CX(x), NULL);
			assert_true(f <= fs);
			assert_true(s.lambda > 0 && isfinite(s.lambda));
		}
		rt_solver_free(&s);
	}
}

/* (4) A deadline in the past stops the solver at once. */
static void test_deadline(void **state)
{
	(void)state;
	static double x[NMAX][3], w[PMAX], d[PMAX];
	const int n = 28, np = rt_npairs(n);
	rng_seed(40);
	rand_pose(n, x, 1.0);
	for (int k = 0; k < np; k++) {
		w[k] = urand(0.1, 2.0);
		d[k] = urand(0.1, 2.0);
	}
	int64_t t0 = rt_now_ns();
	assert_true(t0 > 0);
	assert_true(rt_now_ns() >= t0);

	const int64_t past[] = {t0 - 1000000, 1};
	for (int i = 0; i < 2; i++) {
		rt_solve_info info;
		assert_int_equal(solve_fresh(n, w, d, x, 1000, 0, past[i], &info), 0);
		assert_int_equal(info.deadline_hit, 1);
		assert_int_equal(info.converged, 0);
		assert_in_range(info.iterations, 0, 1);
		assert_true(all_finite(n, CX(x)));
		assert_true(isfinite(info.stress));
	}
	/* far in the future: the iteration budget stops it */
	rt_solve_info info;
	assert_int_equal(
	    solve_fresh(n, w, d, x, 10, 0, rt_now_ns() + 3600 * INT64_C(1000000000), &info), 0);
	assert_int_equal(info.deadline_hit, 0);
	assert_int_equal(info.iterations, 10);
}

/* (5) Non-finite input is rejected and X is left alone. */
static void test_invalid(void **state)
{
	(void)state;
	static double x[NMAX][3], x0[NMAX][3], xc[NMAX][3], w[PMAX], d[PMAX];
	const int n = 10, np = rt_npairs(n);
	rng_seed(50);
	rand_pose(n, x0, 1.0);
	pose_edm(n, CX(x0), d);
	for (int k = 0; k < np; k++)
		w[k] = urand(0.1, 1.0);
	for (int u = 0; u < n; u++)
		for (int i = 0; i < 3; i++)
			x0[u][i] += urand(-0.1, 0.1);

	rt_solver s;
	rt_err err;
	assert_int_equal(rt_solver_init(&s, n, w, &err), 0);
	const double bad[] = {NAN, INFINITY, -INFINITY};
	for (int b = 0; b < 3; b++) {
		rt_solve_info info;
		memcpy(x, x0, sizeof x);
		x[n - 1 - b][b] = bad[b];
		memcpy(xc, x, sizeof x);
		assert_int_equal(rt_solver_solve(&s, d, x, 50, 0, 0, &info), RT_ERR_INVALID);
		assert_memory_equal(x, xc, sizeof x);

		memcpy(x, x0, sizeof x);
		double keep = d[np / 2];
		d[np / 2] = bad[b];
		assert_int_equal(rt_solver_solve(&s, d, x, 50, 0, 0, &info), RT_ERR_INVALID);
		assert_memory_equal(x, x0, sizeof x);
		d[np / 2] = keep;
	}
	/* and it still works afterwards */
	rt_solve_info info;
	memcpy(x, x0, sizeof x);
	assert_int_equal(rt_solver_solve(&s, d, x, 50, 0, 0, &info), 0);
	assert_true(all_finite(n, CX(x)));
	rt_solver_free(&s);

	/* init: n < 2, negative or non-finite weights */
	assert_int_equal(rt_solver_init(&s, 1, w, &err), RT_ERR_INVALID);
	assert_int_equal(rt_solver_init(&s, 0, w, &err), RT_ERR_INVALID);
	for (int b = 0; b < 4; b++) {
		double keep = w[3];
		w[3] = b < 3 ? bad[b] : -1e-300;
		assert_int_equal(rt_solver_init(&s, n, w, &err), RT_ERR_INVALID);
		assert_true(strlen(err.msg) > 0);
		w[3] = keep;
	}
}

/* (6) Two points at the same place with d = 0 between them: no NaN. */
static void test_coincident_points(void **state)
{
	(void)state;
	static double p[NMAX][3], x[NMAX][3], g[NMAX][3], w[PMAX], d[PMAX];
	const int n = 16, np = rt_npairs(n);
	rng_seed(60);
	rand_pose(n, p, 1.0);
	memcpy(p[5], p[3], sizeof p[3]);
	pose_edm(n, CX(p), d);
	assert_true(d[rt_pair_index(n, 3, 5)] == 0);
	fill(np, w, 1.0);
	memcpy(x, p, sizeof x);
	for (int u = 0; u < n; u++)
		for (int i = 0; i < 3; i++)
			if (u != 3 && u != 5)
				x[u][i] += urand(-0.1, 0.1);

	double f = rt_stress(n, w, d, CX(x), g);
	assert_true(isfinite(f));
	assert_true(all_finite(n, CX(g)));

	/* a NaN anywhere would stall or poison the solve */
	rt_solve_info info;
	assert_int_equal(solve_fresh(n, w, d, x, 200, 1e-12, 0, &info), 0);
	assert_true(all_finite(n, CX(x)));
	assert_true(info.iterations > 0);
	assert_true(isfinite(info.stress) && info.stress < 1e-6 * f);

	/* coincident at the start, 0.3 apart in the target: the other pairs
	 * pull them apart, then their own gradient takes over */
	memcpy(x, p, sizeof x);
	p[5][0] += 0.3;
	pose_edm(n, CX(p), d);
	for (int u = 0; u < n; u++)
		for (int i = 0; i < 3; i++)
			if (u != 3 && u != 5)
				x[u][i] += urand(-0.1, 0.1);
	f = rt_stress(n, w, d, CX(x), g);
	assert_true(isfinite(f) && all_finite(n, CX(g)));
	assert_int_equal(solve_fresh(n, w, d, x, 200, 1e-12, 0, &info), 0);
	assert_true(all_finite(n, CX(x)));
	assert_true(info.iterations > 0);
	assert_true(isfinite(info.stress) && info.stress < 1e-6 * f);
	assert_true(fabs(dist(x[3], x[5]) - 0.3) < 1e-3);
}

/* (7) Degenerate problems: zero gradient, zero rows, zero weights. */
static void test_degenerate(void **state)
{
	(void)state;
	static double x[NMAX][3], x0[NMAX][3], w[PMAX], d[PMAX];
	const int n = 9, np = rt_npairs(n);
	rt_solve_info info;

	/* all d = 0 from a coincident start: stress 0, gradient 0 */
	fill(np, w, 1.0);
	fill(np, d, 0.0);
	for (int u = 0; u < n; u++) {
		x[u][0] = 0.5;
		x[u][1] = -0.25;
		x[u][2] = 2;
	}
	assert_int_equal(solve_fresh(n, w, d, x, 100, 1e-9, 0, &info), 0);
	assert_true(all_finite(n, CX(x)));
	assert_true(info.stress == 0);
	assert_int_equal(info.converged, 1);

	/* all d = 0 from a spread start: everything collapses */
	rng_seed(70);
	rand_pose(n, x, 1.0);
	double f0 = rt_stress(n, w, d, CX(x), NULL);
	assert_int_equal(solve_fresh(n, w, d, x, 300, 0, 0, &info), 0);
	assert_true(all_finite(n, CX(x)));
	assert_true(info.stress < 1e-12 * f0);

	/* a zero row: point 4 is free and must not move */
	rand_pose(n, x0, 1.0);
	for (int k = 0; k < np; k++)
		d[k] = urand(0.2, 1.5);
	for (int v = 0; v < n; v++)
		if (v != 4)
			w[rt_pair_index(n, v < 4 ? v : 4, v < 4 ? 4 : v)] = 0;
	memcpy(x, x0, sizeof x);
	assert_int_equal(solve_fresh(n, w, d, x, 200, 1e-10, 0, &info), 0);
	assert_true(all_finite(n, CX(x)));
	assert_memory_equal(x[4], x0[4], sizeof x[4]);
	assert_true(info.stress < rt_stress(n, w, d, CX(x0), NULL));

	/* all weights zero: wscale 0, nothing to do */
	fill(np, w, 0.0);
	memcpy(x, x0, sizeof x);
	assert_int_equal(solve_fresh(n, w, d, x, 100, 1e-9, 0, &info), 0);
	assert_memory_equal(x, x0, sizeof x);
	assert_true(info.stress == 0);
}

/* (7) s^T y <= 0 on the first step (checked here with rt_stress: the first
 * step is x - g / (4 wscale)), so the second iteration runs on the
 * fallback step. Nearly coincident pairs with large targets give negative
 * curvature. */
static void test_negative_curvature(void **state)
{
	(void)state;
	static double x0[NMAX][3], x1[NMAX][3], x[NMAX][3], g0[NMAX][3], g1[NMAX][3], w[PMAX],
	    d[PMAX];
	const int n = 5, np = rt_npairs(n);
	int found = 0;
	rng_seed(80);
	for (int trial = 0; trial < 10000 && found < 5; trial++) {
		rand_pose(n, x0, 1.0);
		for (int i = 0; i < 3; i++)
			x0[1][i] = x0[0][i] + urand(-0.005, 0.005);
		for (int k = 0; k < np; k++) {
			w[k] = urand(0, 1) < 0.5 ? urand(0, 0.1) : 1;
			d[k] = urand(0, 1) < 0.3 ? 0 : urand(0, 3);
		}
		double W = max_row_sum(n, w);
		double f0 = rt_stress(n, w, d, CX(x0), g0);
		for (int u = 0; u < n; u++)
			for (int i = 0; i < 3; i++)
				x1[u][i] = x0[u][i] - g0[u][i] / (4 * W);
		rt_stress(n, w, d, CX(x1), g1);
		double sty = 0;
		for (int u = 0; u < n; u++)
			for (int i = 0; i < 3; i++)
				sty += (x1[u][i] - x0[u][i]) * (g1[u][i] - g0[u][i]);
		if (sty > 0)
			continue;
		found++;
		for (int iters = 2; iters <= 50; iters += 48) {
			rt_solve_info info;
			memcpy(x, x0, sizeof x);
			assert_int_equal(solve_fresh(n, w, d, x, iters, 0, 0, &info), 0);
			assert_true(all_finite(n, CX(x)));
			assert_true(isfinite(info.stress));
			assert_true(info.stress < f0);
			assert_true(info.iterations >= 2);
		}
	}
	assert_int_equal(found, 5);
}

/* ---- Preconditioning, anchors, weight changes ----------------------- */

static double pose_spread(int n, const double (*p)[3])
{
	double c[3] = {0, 0, 0}, s = 0;
	for (int u = 0; u < n; u++)
		for (int i = 0; i < 3; i++)
			c[i] += p[u][i] / n;
	for (int u = 0; u < n; u++)
		for (int i = 0; i < 3; i++)
			s += (p[u][i] - c[i]) * (p[u][i] - c[i]) / n;
	return sqrt(s);
}

static double max_abs_diff(int n, const double (*a)[3], const double (*b)[3])
{
	double e = 0;
	for (int u = 0; u < n; u++)
		for (int i = 0; i < 3; i++)
			e = fmax(e, fabs(a[u][i] - b[u][i]));
	return e;
}

/* Largest relative distance error of x against the targets d. */
static double edm_rel_err(int n, const double (*x)[3], const double *d)
{
	double e = 0;
	for (int u = 0; u < n; u++)
		for (int v = u + 1; v < n; v++) {
			double t = d[rt_pair_index(n, u, v)];
			e = fmax(e, fabs(dist(x[u], x[v]) - t) / t);
		}
	return e;
}

/* mu sum_u |x_u - a_u|^2, computed independently of the solver. */
static double anchor_term(int n, const double (*x)[3], const double (*a)[3], double mu)
{
	double f = 0;
	for (int u = 0; u < n; u++)
		for (int i = 0; i < 3; i++)
			f += (x[u][i] - a[u][i]) * (x[u][i] - a[u][i]);
	return mu * f;
}

static void perturb(int n, const double (*p)[3], double (*x)[3], double amp)
{
	for (int u = 0; u < n; u++)
		for (int i = 0; i < 3; i++)
			x[u][i] = p[u][i] + urand(-amp, amp);
}

/* Init a solver, preconditioned with anchor weight mu if pre. */
static void init_solver(rt_solver *s, int n, const double *w, int pre, double mu)
{
	rt_err err;
	assert_int_equal(rt_solver_init(s, n, w, &err), 0);
	if (pre) {
		int rc = rt_solver_precondition(s, 1, mu, &err);
		if (rc)
			fail_msg("precondition: %s", err.msg);
		assert_non_null(s->minv);
	}
}

/* Two solves must agree bit for bit (same X and same info). */
static void assert_same_solve(int n, const double (*x1)[3], const double (*x2)[3],
                              const rt_solve_info *i1, const rt_solve_info *i2)
{
	assert_memory_equal(x1, x2, (size_t)n * sizeof *x1);
	assert_int_equal(i1->iterations, i2->iterations);
	assert_int_equal(i1->evaluations, i2->evaluations);
	assert_int_equal(i1->converged, i2->converged);
	assert_memory_equal(&i1->stress, &i2->stress, sizeof i1->stress);
}

/* The preconditioner of rt_solver.h, built independently (n <=
 * RT_SOLVER_GN_MAX): P = sum_{u<v} w_uv (e e^T + RT_SOLVER_GN_ISO I3) (x)
 * (1_u - 1_v)(1_u - 1_v)^T + mu I + (11^T / n) (x) I3, e the unit vector
 * from x_v to x_u, in coordinate-major order (row c n + u), and z = P^-1 g
 * by Gaussian elimination with partial pivoting. */
#define NMAX3 (3 * NMAX)
static void gn_apply_ref(int n, const double *w, const double (*x)[3], double mu,
                         const double (*g)[3], double (*z)[3])
{
	static double m[NMAX3][NMAX3 + 1];
	const int N = 3 * n;
	for (int i = 0; i < N; i++)
		for (int j = 0; j <= N; j++)
			m[i][j] = 0;
	for (int c = 0; c < 3; c++)
		for (int u = 0; u < n; u++) {
			for (int v = 0; v < n; v++)
				m[c * n + u][c * n + v] += 1.0 / n;
			m[c * n + u][c * n + u] += mu;
			m[c * n + u][N] = g[u][c];
		}
	for (int u = 0; u < n; u++)
		for (int v = u + 1; v < n; v++) {
			const double wk = w[rt_pair_index(n, u, v)];
			double e[3], r = dist(x[u], x[v]);
			for (int i = 0; i < 3; i++)
				e[i] = r > 0 ? (x[u][i] - x[v][i]) / r : 0;
			for (int c = 0; c < 3; c++)
				for (int c2 = 0; c2 < 3; c2++) {
					const double b = wk * (e[c] * e[c2] +
					                       (c == c2) * (RT_SOLVER_GN_ISO + (r > 0 ? 0 : 1.0 / 3)));
					m[c * n + u][c2 * n + u] += b;
					m[c * n + v][c2 * n + v] += b;
					m[c * n + u][c2 * n + v] -= b;
					m[c * n + v][c2 * n + u] -= b;
				}
		}
	for (int j = 0; j < N; j++) {
		int piv = j;
		for (int i = j + 1; i < N; i++)
			if (fabs(m[i][j]) > fabs(m[piv][j]))
				piv = i;
		assert_true(fabs(m[piv][j]) > 0);
		for (int v = 0; v <= N; v++) {
			double t = m[j][v];
			m[j][v] = m[piv][v];
			m[piv][v] = t;
		}
		for (int i = j + 1; i < N; i++) {
			double f = m[i][j] / m[j][j];
			for (int v = j; v <= N; v++)
				m[i][v] -= f * m[j][v];
		}
	}
	static double zz[NMAX3];
	for (int j = N - 1; j >= 0; j--) {
		double t = m[j][N];
		for (int v = j + 1; v < N; v++)
			t -= m[j][v] * zz[v];
		zz[j] = t / m[j][j];
	}
	for (int c = 0; c < 3; c++)
		for (int u = 0; u < n; u++)
			z[u][c] = zz[c * n + u];
}

/* A preconditioned solver on the portable kernels: the exact (double)
 * replays below are against it; the SIMD paths are compared with it in
 * test_isa_agree. */
static void init_scalar(rt_solver *s, int n, const double *w, double mu)
{
	init_solver(s, n, w, 1, mu);
	assert_int_equal(rt_solver_set_isa(s, RT_ISA_SCALAR), 0);
}

/* Fewest iterations after which a fresh solver (preconditioned or not)
 * from x0 has a best iterate with stress <= target: the iterates of a
 * k-iteration solve are the first k of a longer one and the best stress
 * can only go down with k, so bisect. Independent of the stop tests
 * (which differ between the two modes); gtol < 0 never stops. */
static int iters_to_stress(int n, const double *w, const double *d, const double (*x0)[3],
                           int pre, double target, int kmax)
{
	static double x[NMAX][3];
	int lo = 0, hi = kmax; /* stress(lo) > target, stress(hi) <= target */
	for (int k = -1; hi - lo > 1 || k < 0;) {
		k = k < 0 ? hi : lo + (hi - lo) / 2;
		rt_solver s;
		rt_solve_info info;
		init_solver(&s, n, w, pre, 0);
		memcpy(x, x0, (size_t)n * sizeof *x);
		assert_int_equal(rt_solver_solve(&s, d, x, k, -1, 0, &info), 0);
		rt_solver_free(&s);
		assert_int_equal(info.converged, 0);
		if (k == kmax && !(info.stress <= target))
			fail_msg("n=%d pre=%d: stress %g > %g after %d iterations", n, pre,
			         info.stress, target, kmax);
		if (info.stress <= target)
			hi = k;
		else
			lo = k;
	}
	return hi;
}

/* Preconditioned solve recovers an exact EDM with random positive weights
 * (log-uniform over three decades), in fewer iterations than the plain
 * solver from the same start. Both are run to convergence (each with its
 * own stop test) and must recover the distances; the iteration counts are
 * compared at equal accuracy, the iterations needed to bring the stress
 * below 1e-18 of sum d^2. Per instance this is not a theorem, so the
 * comparison is over the set: the preconditioned solver must be faster on
 * at least 4 of the 6 instances and take at most 90 % of the plain
 * solver's iterations in total (measured: faster on all six, about a fifth
 * of the iterations). */
static void precond_recover_edm(int n, uint64_t seed)
{
	static double p[NMAX][3], x0[NMAX][3], xa[NMAX][3], xb[NMAX][3], w[PMAX], d[PMAX];
	const int np = rt_npairs(n), instances = 6;
	int sum_plain = 0, sum_pre = 0, wins = 0;
	for (int inst = 0; inst < instances; inst++) {
		rng_seed(seed + 1000 * (uint64_t)inst);
		rand_pose(n, p, 1.0);
		pose_edm(n, CX(p), d);
		for (int k = 0; k < np; k++)
			w[k] = exp(urand(log(0.01), log(10.0)));
		perturb(n, CX(p), x0, 0.15 * pose_spread(n, CX(p)));
		double dd = 0;
		for (int k = 0; k < np; k++)
			dd += d[k] * d[k];
		assert_true(rt_stress(n, w, d, CX(x0), NULL) > 1e-5 * dd);

		rt_solver s;
		rt_solve_info plain, pre;
		memcpy(xa, x0, sizeof xa);
		init_solver(&s, n, w, 0, 0);
		assert_int_equal(rt_solver_solve(&s, d, xa, 5000, 1e-10, 0, &plain), 0);
		rt_solver_free(&s);
		memcpy(xb, x0, sizeof xb);
		init_solver(&s, n, w, 1, 0);
		assert_int_equal(rt_solver_solve(&s, d, xb, 5000, 1e-10, 0, &pre), 0);
		rt_solver_free(&s);
		assert_int_equal(plain.converged, 1);
		assert_int_equal(pre.converged, 1);
		double ea = edm_rel_err(n, CX(xa), d), eb = edm_rel_err(n, CX(xb), d);
		if (eb > 1e-6)
			fail_msg("n=%d: preconditioned: relative distance error %g", n, eb);
		if (ea > 1e-6)
			fail_msg("n=%d: plain: relative distance error %g", n, ea);
		assert_true(fabs(pre.stress - rt_stress(n, w, d, CX(xb), NULL)) <= 1e-12 * dd);

		const double target = 1e-18 * dd;
		const int ka = iters_to_stress(n, w, d, CX(x0), 0, target, 5000);
		const int kb = iters_to_stress(n, w, d, CX(x0), 1, target, 5000);
		print_message("n=%d instance %d: to converge: plain %d, preconditioned %d; "
		              "to stress %.0e: plain %d, preconditioned %d\n",
		              n, inst, plain.iterations, pre.iterations, target, ka, kb);
		sum_plain += ka;
		sum_pre += kb;
		wins += kb < ka;
	}
	print_message("n=%d: %d instances, preconditioned faster on %d, %d vs %d "
	              "iterations in total\n",
	              n, instances, wins, sum_pre, sum_plain);
	if (wins < 4 || sum_pre > 0.9 * sum_plain)
		fail_msg("n=%d: preconditioned faster on %d of %d, %d vs %d iterations", n, wins,
		         instances, sum_pre, sum_plain);
}

static void test_precond_recover_edm_20(void **state)
{
	(void)state;
	precond_recover_edm(20, 121);
}

static void test_precond_recover_edm_31(void **state)
{
	(void)state;
	precond_recover_edm(31, 122);
}

/* The anchor term. max_iters = 0: X is kept and info->stress is eq. 5
 * alone (rt_solver.h: "without the anchor term"), anchor or not. One plain
 * iteration of a fresh solver is the safe step X - grad / (4 wscale)
 * (accepted at t = 1 for mu <= wscale), which exposes the objective's
 * gradient: grad = grad stress + 2 mu (X - A) with the anchor, grad
 * stress once removed (a NULL, mu = 0, mu < 0). a is copied, so the caller
 * may reuse its buffer. Preconditioned, the zero-iteration report is the
 * same. */
static void test_anchor_zero_iters(void **state)
{
	(void)state;
	static double x[NMAX][3], x0[NMAX][3], g[NMAX][3], a[NMAX][3], a0[NMAX][3], w[PMAX],
	    d[PMAX];
	rng_seed(130);
	for (int n = 2; n <= 34; n += 8) {
		const int np = rt_npairs(n);
		for (int k = 0; k < np; k++) {
			w[k] = urand(0.1, 2.0);
			d[k] = urand(0.1, 2.0);
		}
		rand_pose(n, x0, 1.0);
		rand_pose(n, a0, 1.0);
		const double W = max_row_sum(n, w);
		const double mu = urand(0.05, 1.0) * W;
		const double f = rt_stress(n, w, d, CX(x0), g);
		assert_true(anchor_term(n, CX(x0), CX(a0), mu) > 1e-6 * f);
		for (int pre = 0; pre < 2; pre++) {
			rt_solver s;
			rt_solve_info info;
			init_solver(&s, n, w, pre, pre ? mu : 0);
			memcpy(a, a0, sizeof a);
			rt_solver_set_anchor(&s, CX(a), mu);
			rand_pose(n, a, 5.0); /* the solver has its own copy */

			memcpy(x, x0, sizeof x);
			assert_int_equal(rt_solver_solve(&s, d, x, 0, 0, 0, &info), 0);
			assert_int_equal(info.iterations, 0);
			assert_int_equal(info.evaluations, 1);
			assert_memory_equal(x, x0, sizeof x);
			/* single precision when an AVX-512 preconditioned solve
			 * ended in its single-precision phase (rt_solver.h) */
			const double tol = pre && s.isa == RT_ISA_AVX512 ? 1e-5 : 1e-12;
			if (!(fabs(info.stress - f) <= tol * f))
				fail_msg("n=%d pre=%d: anchored, 0 iterations: stress %.17g, "
				         "expected eq. 5 %.17g",
				         n, pre, info.stress, f);
			rt_solver_set_anchor(&s, NULL, 0);
			assert_int_equal(rt_solver_solve(&s, d, x, 0, 0, 0, &info), 0);
			assert_true(fabs(info.stress - f) <= tol * f);
			rt_solver_free(&s);
		}

		/* one plain step: r = 0 anchored; r = 1..3 removed (NULL, 0,
		 * -mu); r = 4 anchored again after a removal */
		for (int r = 0; r < 5; r++) {
			rt_solver s;
			rt_solve_info info;
			init_solver(&s, n, w, 0, 0);
			memcpy(a, a0, sizeof a);
			rt_solver_set_anchor(&s, CX(a), mu);
			if (r >= 1 && r <= 3)
				rt_solver_set_anchor(&s, r == 1 ? NULL : CX(a0),
				                     r == 1 ? mu : r == 2 ? 0.0 : -mu);
			if (r == 4) {
				rt_solver_set_anchor(&s, CX(a0), 0);
				rt_solver_set_anchor(&s, CX(a0), mu);
			}
			rand_pose(n, a, 5.0);
			const int anchored = r == 0 || r == 4;
			memcpy(x, x0, sizeof x);
			assert_int_equal(rt_solver_solve(&s, d, x, 1, 0, 0, &info), 0);
			rt_solver_free(&s);
			assert_int_equal(info.iterations, 1);
			assert_int_equal(info.evaluations, 2);
			double err = 0, scale = 0;
			for (int u = 0; u < n; u++)
				for (int i = 0; i < 3; i++) {
					double gi = g[u][i];
					if (anchored)
						gi += 2 * mu * (x0[u][i] - a0[u][i]);
					double step = gi / (4 * W);
					err = fmax(err, fabs(x[u][i] - (x0[u][i] - step)));
					scale = fmax(scale, fabs(step));
				}
			if (err > 1e-10 * scale)
				fail_msg("n=%d r=%d (%s): first step off by %g (step %g)", n, r,
				         anchored ? "anchored" : "no anchor", err, scale);
			/* n = 2: one step solves it exactly; compare on the
			 * problem's scale */
			const double f1 = rt_stress(n, w, d, CX(x), NULL);
			assert_true(fabs(info.stress - f1) <= 1e-12 * (f1 + f));
		}
	}
}

/* The line search on the anchored objective F = stress + mu |X - A|^2,
 * plain: with a much too long spectral step left in s.lambda the first
 * iteration backtracks (quadratic interpolation, as in
 * test_line_search_replay) and the stress-only trials must include the
 * anchor term. Replayed with rt_stress + anchor_term. (The preconditioned
 * line search: test_precond_line_search.) */
static void test_anchor_line_search_replay(void **state)
{
	(void)state;
	static double x0[NMAX][3], x[NMAX][3], xt[NMAX][3], g[NMAX][3], a[NMAX][3], w[PMAX],
	    d[PMAX];
	for (int trial = 0; trial < 8; trial++) {
		const int n = 6 + 4 * trial, np = rt_npairs(n);
		rng_seed(135 + trial);
		rand_pose(n, x0, 1.0);
		rand_pose(n, a, 1.0);
		for (int k = 0; k < np; k++) {
			w[k] = urand(0.1, 2.0);
			d[k] = urand(0.1, 2.0);
		}
		const double mu = urand(0.2, 1.0) * max_row_sum(n, w);
		const double F0 = rt_stress(n, w, d, CX(x0), g) + anchor_term(n, CX(x0), CX(a), mu);
		for (int u = 0; u < n; u++)
			for (int i = 0; i < 3; i++)
				g[u][i] += 2 * mu * (x0[u][i] - a[u][i]);
		double gz = 0;
		for (int u = 0; u < n; u++)
			for (int i = 0; i < 3; i++)
				gz += g[u][i] * g[u][i];

		rt_solver s;
		init_solver(&s, n, w, 0, 0);
		rt_solver_set_anchor(&s, CX(a), mu);
		const double lambda = 8.0 / s.wscale * (1 + trial);
		s.lambda = lambda;

		const double gd = -lambda * gz;
		double t = 1, ft = 0;
		int trials = 0;
		for (;;) {
			for (int u = 0; u < n; u++)
				for (int i = 0; i < 3; i++)
					xt[u][i] = x0[u][i] + (-t * lambda) * g[u][i];
			ft = rt_stress(n, w, d, CX(xt), NULL) + anchor_term(n, CX(xt), CX(a), mu);
			trials++;
			if (ft <= F0 + 1e-4 * t * gd)
				break;
			double tq = -gd * t * t / (2 * (ft - F0 - t * gd));
			tq = tq < 0.1 * t ? 0.1 * t : tq > 0.5 * t ? 0.5 * t : tq;
			t = tq;
			assert_true(trials < 20);
		}
		assert_true(trials > 1); /* backtracked: stress-only trials */

		rt_solve_info info;
		memcpy(x, x0, sizeof x);
		assert_int_equal(rt_solver_solve(&s, d, x, 1, 0, 0, &info), 0);
		rt_solver_free(&s);
		assert_int_equal(info.iterations, 1);
		if (info.evaluations != 1 + trials + 1)
			fail_msg("n=%d: %d evaluations, replay: %d trials", n, info.evaluations,
			         trials);
		double err = max_abs_diff(n, CX(x), CX(xt)), scale = max_abs_diff(n, CX(x0), CX(xt));
		if (err > 1e-9 * scale)
			fail_msg("n=%d: accepted point off by %g (step %g)", n, err, scale);
		const double f1 = rt_stress(n, w, d, CX(x), NULL);
		assert_true(fabs(info.stress - f1) <= 1e-12 * f1);
	}
}

/* Consistent d from pose P, anchor a = P + t: the stress is zero on every
 * rigid motion of P, the anchor picks P + t (objective 0, the global
 * minimum). Plain and preconditioned (with the anchor's mu, and with mu 0
 * in the preconditioner), from a perturbed, unshifted start. */
static void test_anchor_translation(void **state)
{
	(void)state;
	static double p[NMAX][3], a[NMAX][3], x0[NMAX][3], x[NMAX][3], w[PMAX], d[PMAX];
	const double t[3] = {0.3, -0.2, 0.45};
	for (int trial = 0; trial < 4; trial++) {
		const int n = 12 + 7 * trial, np = rt_npairs(n); /* 12 .. 33 */
		rng_seed(140 + trial);
		rand_pose(n, p, 1.0);
		pose_edm(n, CX(p), d);
		for (int k = 0; k < np; k++)
			w[k] = urand(0.1, 2.0);
		for (int u = 0; u < n; u++)
			for (int i = 0; i < 3; i++)
				a[u][i] = p[u][i] + t[i];
		const double spread = pose_spread(n, CX(p));
		perturb(n, CX(p), x0, 0.1 * spread);
		const double mu = trial % 2 ? 0.05 : 1.0;
		for (int mode = 0; mode < 3; mode++) {
			rt_solver s;
			rt_solve_info info;
			init_solver(&s, n, w, mode > 0, mode == 1 ? mu : 0);
			rt_solver_set_anchor(&s, CX(a), mu);
			memcpy(x, x0, sizeof x);
			const double f0 = rt_stress(n, w, d, CX(x), NULL) + anchor_term(n, CX(x), CX(a), mu);
			assert_int_equal(rt_solver_solve(&s, d, x, 20000, 1e-13, 0, &info), 0);
			rt_solver_free(&s);
			double e = max_abs_diff(n, CX(x), CX(a));
			print_message("n=%d mu=%g mode=%d: %d iterations, |x - (P + t)| = %.3g\n", n,
			              mu, mode, info.iterations, e);
			if (e > 1e-6 * spread)
				fail_msg("n=%d mu=%g mode=%d: result is %g from P + t (%d "
				         "iterations, objective %g from %g)",
				         n, mu, mode, e, info.iterations, info.stress, f0);
			/* eq. 5 alone */
			const double fx = rt_stress(n, w, d, CX(x), NULL);
			assert_true(fabs(info.stress - fx) <= 1e-12 * f0);
		}
	}
}

/* The preconditioned method's first step, replayed independently (on the
 * portable kernels): the direction is -gamma P^-1 grad with gamma = 1/2
 * (the Gauss-Newton step; P is half the Hessian), P at the start
 * (gn_apply_ref), and the Armijo search from t = 1 backtracks by
 * safeguarded quadratic interpolation until F(t) <= F + 1e-4 t g^T d, F
 * the objective (with the anchor when there is one; P then has mu I).
 * Random non-Euclidean targets, some zero weights, weights rescaled (the
 * step is scale-free). The solver applies P^-1 in single precision: the
 * accepted point agrees to 1e-3 of the step (measured: 2e-5 at worst). */
static void precond_first_step(int n, const double *w, const double *d, const double (*x0)[3],
                               const double (*a)[3], double mu, double mu_pre, int *backtracked)
{
	static double g[NMAX][3], z[NMAX][3], xt[NMAX][3], x[NMAX][3];
	const double F0 = rt_stress(n, w, d, x0, g) + (a ? anchor_term(n, x0, a, mu) : 0);
	if (a)
		for (int u = 0; u < n; u++)
			for (int i = 0; i < 3; i++)
				g[u][i] += 2 * mu * (x0[u][i] - a[u][i]);
	gn_apply_ref(n, w, x0, mu_pre, CX(g), z);
	double gd = 0;
	for (int u = 0; u < n; u++)
		for (int i = 0; i < 3; i++)
			gd -= 0.5 * g[u][i] * z[u][i];
	assert_true(gd < 0);
	double t = 1, ft;
	int trials = 0;
	for (;;) {
		for (int u = 0; u < n; u++)
			for (int i = 0; i < 3; i++)
				xt[u][i] = x0[u][i] - t * 0.5 * z[u][i];
		ft = rt_stress(n, w, d, CX(xt), NULL) + (a ? anchor_term(n, CX(xt), a, mu) : 0);
		trials++;
		if (ft <= F0 + 1e-4 * t * gd)
			break;
		double tq = -gd * t * t / (2 * (ft - F0 - t * gd));
		tq = tq < 0.1 * t ? 0.1 * t : tq > 0.5 * t ? 0.5 * t : tq;
		t = tq;
		assert_true(trials < 20);
	}
	*backtracked += trials > 1;

	rt_solver s;
	rt_solve_info info;
	init_scalar(&s, n, w, mu_pre);
	if (a)
		rt_solver_set_anchor(&s, a, mu);
	memcpy(x, x0, (size_t)n * sizeof *x);
	assert_int_equal(rt_solver_solve(&s, d, x, 1, 0, 0, &info), 0);
	rt_solver_free(&s);
	assert_int_equal(info.iterations, 1);
	assert_int_equal(info.rebuilds, 1);
	if (info.evaluations != 1 + trials + (trials > 1))
		fail_msg("n=%d: %d evaluations, replay: %d trials", n, info.evaluations, trials);
	const double err = max_abs_diff(n, CX(x), CX(xt)), step = max_abs_diff(n, CX(xt), x0);
	if (!(err <= 1e-3 * step))
		fail_msg("n=%d mu=%g: first step off by %g (step %g, t %g)", n, a ? mu : 0, err, step,
		         t);
	const double F1 = rt_stress(n, w, d, CX(x), NULL) + (a ? anchor_term(n, CX(x), a, mu) : 0);
	assert_true(F1 < F0);
	const double f1 = rt_stress(n, w, d, CX(x), NULL);
	assert_true(fabs(info.stress - f1) <= 1e-12 * f1 + 1e-300);
}

static void test_precond_first_step(void **state)
{
	(void)state;
	static double x0[NMAX][3], a[NMAX][3], w[PMAX], ws[PMAX], d[PMAX];
	const double scales[] = {1.0, 1e-4, 1e4};
	int backtracked = 0, runs = 0;
	rng_seed(150);
	for (int trial = 0; trial < 24; trial++) {
		const int n = 3 + trial * 37 % 38, np = rt_npairs(n); /* 3 .. 40 */
		for (int k = 0; k < np; k++) {
			w[k] = n > 6 && k % 7 == 3 ? 0 : urand(0.05, 3.0);
			d[k] = urand(0.05, 2.5);
		}
		rand_pose(n, x0, 1.0);
		for (int sc = 0; sc < 3; sc++) {
			for (int k = 0; k < np; k++)
				ws[k] = w[k] * scales[sc];
			precond_first_step(n, ws, d, CX(x0), NULL, 0, 0, &backtracked);
			runs++;
		}
		/* anchored, preconditioner built for the anchor's mu */
		const double mu = urand(0.05, 2.0);
		rand_pose(n, a, 1.0);
		precond_first_step(n, w, d, CX(x0), CX(a), mu, mu, &backtracked);
		runs++;
	}
	print_message("first preconditioned steps: %d of %d backtracked\n", backtracked, runs);
}

/* The preconditioned stop test (rt_solver.h): max_u |(P^-1 grad)_u| <=
 * gtol * dscale, grad the objective's gradient (with the anchor term), P
 * at X (gn_apply_ref). Single precision in the solver's P^-1: thresholds
 * 1e-4 apart. */
static void test_precond_stop_test(void **state)
{
	(void)state;
	static double x[NMAX][3], g[NMAX][3], z[NMAX][3], a[NMAX][3], w[PMAX], d[PMAX];
	const int n = 17, np = rt_npairs(n);
	rng_seed(155);
	for (int anchored = 0; anchored < 2; anchored++) {
		rand_pose(n, x, 1.0);
		rand_pose(n, a, 1.0);
		double dmax = 0;
		for (int k = 0; k < np; k++) {
			w[k] = urand(0.1, 4.0);
			d[k] = urand(0.1, 2.0);
			dmax = fmax(dmax, d[k]);
		}
		const double mu = anchored ? 0.7 : 0;
		rt_stress(n, w, d, CX(x), g);
		for (int u = 0; u < n && anchored; u++)
			for (int i = 0; i < 3; i++)
				g[u][i] += 2 * mu * (x[u][i] - a[u][i]);
		gn_apply_ref(n, w, CX(x), mu, CX(g), z);
		double zmax = 0;
		for (int u = 0; u < n; u++)
			zmax = fmax(zmax, sqrt(z[u][0] * z[u][0] + z[u][1] * z[u][1] + z[u][2] * z[u][2]));
		assert_true(zmax > 0);
		const double gtol = zmax / dmax;
		const double tols[] = {gtol * (1 + 1e-4), gtol * (1 - 1e-4), 2 * gtol};
		for (int t = 0; t < 3; t++) {
			rt_solver s;
			rt_solve_info info;
			init_scalar(&s, n, w, mu);
			if (anchored)
				rt_solver_set_anchor(&s, CX(a), mu);
			assert_int_equal(rt_solver_solve(&s, d, x, t == 2 ? 100 : 0, tols[t], 0,
			                                 &info),
			                 0);
			rt_solver_free(&s);
			if (info.converged != (t != 1))
				fail_msg("anchored=%d gtol=%.17g (threshold %.17g): converged %d", anchored,
				         tols[t], gtol, info.converged);
			assert_int_equal(info.iterations, 0);
		}
	}
}

/* The preconditioned line search, forced to backtrack: the preconditioner
 * assumes no anchor (mu_pre = 0: the translations get the unit weight of
 * 11^T / n) while the objective pulls towards an anchor shifted far away
 * with mu = 5, so the first step moves the body five to ten times too far
 * along the shift and the search must cut it back (the stress-only
 * trials include the anchor). Replayed as in precond_first_step. */
static void test_precond_line_search(void **state)
{
	(void)state;
	static double x0[NMAX][3], a[NMAX][3], w[PMAX], d[PMAX];
	int backtracked = 0, runs = 0;
	for (int trial = 0; trial < 12; trial++) {
		const int n = 5 + 3 * trial, np = rt_npairs(n);
		rng_seed(170 + trial);
		rand_pose(n, x0, 1.0);
		for (int k = 0; k < np; k++) {
			w[k] = urand(0.1, 2.0);
			d[k] = urand(0.1, 2.0);
		}
		for (int u = 0; u < n; u++)
			for (int i = 0; i < 3; i++)
				a[u][i] = x0[u][i] + 3.0 * (i + 1);
		precond_first_step(n, w, d, CX(x0), CX(a), 5.0, 0, &backtracked);
		runs++;
	}
	print_message("misjudged anchors: %d of %d first steps backtracked\n", backtracked, runs);
	assert_int_equal(backtracked, runs);
}

/* rt_solver_set_weights: bad weights are rejected and change nothing (the
 * solver is not left pointing at the rejected array either); a good change
 * solves exactly like a fresh solver built with the new weights. */
static void test_set_weights(void **state)
{
	(void)state;
	static double x0[NMAX][3], x1[NMAX][3], x2[NMAX][3], w1[PMAX], w2[PMAX], bad[PMAX],
	    d[PMAX];
	const double poison[] = {-0.5, -1e-300, NAN, INFINITY, -INFINITY};
	for (int trial = 0; trial < 4; trial++) {
		const int n = 8 + 7 * trial, np = rt_npairs(n); /* 8 .. 29 */
		rng_seed(160 + trial);
		for (int k = 0; k < np; k++) {
			w1[k] = urand(0.1, 2.0);
			w2[k] = k % 3 == 0 ? urand(2.0, 6.0) : urand(0.0, 0.5);
			d[k] = urand(0.1, 2.5); /* not an EDM: the weights matter */
		}
		rand_pose(n, x0, 1.0);
		const double W1 = max_row_sum(n, w1), W2 = max_row_sum(n, w2);

		for (int pre = 0; pre < 2; pre++) {
			rt_solver s1, s2;
			rt_solve_info i1, i2;
			/* reported stress: single precision on the AVX-512
			 * preconditioned path (rt_solver.h) */
			const double stol = pre && rt_solver_isa_best() == RT_ISA_AVX512 ? 1e-5 : 1e-12;

			/* rejected changes */
			init_solver(&s1, n, w1, pre, 0);
			init_solver(&s2, n, w1, pre, 0);
			assert_int_equal(rt_solver_set_weights(&s1, NULL), RT_ERR_INVALID);
			for (int b = 0; b < 5; b++) {
				memcpy(bad, w2, sizeof bad);
				bad[(b * 11) % np] = poison[b];
				assert_int_equal(rt_solver_set_weights(&s1, bad), RT_ERR_INVALID);
				assert_ptr_equal(s1.w, w1);
				assert_true(fabs(s1.wscale - W1) <= 1e-12 * W1);
			}
			memcpy(bad, w2, sizeof bad); /* would be used if still referenced */
			for (int frame = 0; frame < 3; frame++) {
				memcpy(x1, x0, sizeof x1);
				memcpy(x2, x0, sizeof x2);
				assert_int_equal(rt_solver_solve(&s1, d, x1, 25, 0, 0, &i1), 0);
				assert_int_equal(rt_solver_solve(&s2, d, x2, 25, 0, 0, &i2), 0);
				assert_same_solve(n, CX(x1), CX(x2), &i1, &i2);
				assert_true(fabs(i1.stress - rt_stress(n, w1, d, CX(x1), NULL)) <=
				            stol * i1.stress);
			}
			rt_solver_free(&s2);

			/* accepted change, after a history with w1: with the spectral
			 * step reset (unset, as after init) the solve is a fresh
			 * solver's with w2 */
			assert_int_equal(rt_solver_set_weights(&s1, w2), 0);
			assert_ptr_equal(s1.w, w2);
			assert_true(fabs(s1.wscale - W2) <= 1e-12 * W2);
			s1.lambda = 0;
			init_solver(&s2, n, w2, pre, 0);
			for (int frame = 0; frame < 3; frame++) {
				memcpy(x1, x0, sizeof x1);
				memcpy(x2, x0, sizeof x2);
				assert_int_equal(rt_solver_solve(&s1, d, x1, 40, 0, 0, &i1), 0);
				assert_int_equal(rt_solver_solve(&s2, d, x2, 40, 0, 0, &i2), 0);
				assert_same_solve(n, CX(x1), CX(x2), &i1, &i2);
				assert_true(fabs(i1.stress - rt_stress(n, w2, d, CX(x1), NULL)) <=
				            stol * i1.stress);
			}
			rt_solver_free(&s1);
			rt_solver_free(&s2);

			/* accepted change before any solve (no step reset needed):
			 * s1 changes the weights, then is preconditioned; s3 is
			 * preconditioned with w1, then changes them (the
			 * preconditioner is rebuilt for w2) */
			assert_int_equal(rt_solver_init(&s1, n, w1, NULL), 0);
			assert_int_equal(rt_solver_set_weights(&s1, w2), 0);
			if (pre)
				assert_int_equal(rt_solver_precondition(&s1, 1, 0, NULL), 0);
			rt_solver s3;
			init_solver(&s3, n, w1, pre, 0);
			assert_int_equal(rt_solver_set_weights(&s3, w2), 0);
			init_solver(&s2, n, w2, pre, 0);
			memcpy(x1, x0, sizeof x1);
			memcpy(x2, x0, sizeof x2);
			assert_int_equal(rt_solver_solve(&s1, d, x1, 60, 0, 0, &i1), 0);
			assert_int_equal(rt_solver_solve(&s2, d, x2, 60, 0, 0, &i2), 0);
			assert_same_solve(n, CX(x1), CX(x2), &i1, &i2);
			memcpy(x1, x0, sizeof x1);
			assert_int_equal(rt_solver_solve(&s3, d, x1, 60, 0, 0, &i1), 0);
			assert_same_solve(n, CX(x1), CX(x2), &i1, &i2);
			/* the change did something: w1 gives another result */
			rt_solver s4;
			init_solver(&s4, n, w1, pre, 0);
			memcpy(x1, x0, sizeof x1);
			assert_int_equal(rt_solver_solve(&s4, d, x1, 60, 0, 0, &i1), 0);
			assert_true(max_abs_diff(n, CX(x1), CX(x2)) > 1e-6);
			rt_solver_free(&s1);
			rt_solver_free(&s2);
			rt_solver_free(&s3);
			rt_solver_free(&s4);
		}

		/* preconditioned: a disconnected graph is rejected, old weights
		 * (and their preconditioner) kept */
		rt_solver s1, s2;
		rt_solve_info i1, i2;
		init_solver(&s1, n, w1, 1, 0);
		init_solver(&s2, n, w1, 1, 0);
		memcpy(bad, w2, sizeof bad);
		for (int v = 1; v < n; v++)
			bad[rt_pair_index(n, 0, v)] = 0; /* point 0 isolated */
		assert_int_equal(rt_solver_set_weights(&s1, bad), RT_ERR_INVALID);
		assert_ptr_equal(s1.w, w1);
		assert_non_null(s1.minv);
		memcpy(x1, x0, sizeof x1);
		memcpy(x2, x0, sizeof x2);
		assert_int_equal(rt_solver_solve(&s1, d, x1, 25, 0, 0, &i1), 0);
		assert_int_equal(rt_solver_solve(&s2, d, x2, 25, 0, 0, &i2), 0);
		assert_same_solve(n, CX(x1), CX(x2), &i1, &i2);
		rt_solver_free(&s1);
		rt_solver_free(&s2);
	}
}

/* rt_solver_precondition: a disconnected pair graph with mu = 0 is
 * rejected (preconditioning stays off: the solver still works, as a plain
 * one); with mu > 0 the same graph is accepted, and with the anchor the
 * solve is well posed (the isolated point goes to its anchor). Bad mu is
 * rejected. */
static void test_precond_disconnected(void **state)
{
	(void)state;
	static double p[NMAX][3], a[NMAX][3], x0[NMAX][3], x1[NMAX][3], x2[NMAX][3], w[PMAX],
	    d[PMAX];
	const int n = 14, np = rt_npairs(n);
	rng_seed(170);
	rand_pose(n, p, 1.0);
	pose_edm(n, CX(p), d);
	for (int shape = 0; shape < 2; shape++) {
		for (int k = 0; k < np; k++)
			w[k] = urand(0.2, 2.0);
		if (shape == 0) { /* point 5 isolated */
			for (int v = 0; v < n; v++)
				if (v != 5)
					w[rt_pair_index(n, v < 5 ? v : 5, v < 5 ? 5 : v)] = 0;
		} else { /* two components: 0..5 and 6..13 */
			for (int u = 0; u < 6; u++)
				for (int v = 6; v < n; v++)
					w[rt_pair_index(n, u, v)] = 0;
		}
		rt_solver s, s2;
		rt_err err;
		rt_solve_info i1, i2;
		assert_int_equal(rt_solver_init(&s, n, w, &err), 0);
		err.msg[0] = 0;
		assert_int_equal(rt_solver_precondition(&s, 1, 0, &err), RT_ERR_INVALID);
		assert_true(strlen(err.msg) > 0);
		assert_null(s.minv);
		assert_int_equal(rt_solver_precondition(&s, 1, 0, NULL), RT_ERR_INVALID);
		/* on again after being on: still rejected, and off */
		assert_int_equal(rt_solver_precondition(&s, 1, 0.5, &err), 0);
		assert_int_equal(rt_solver_precondition(&s, 1, 0, &err), RT_ERR_INVALID);
		assert_null(s.minv);
		/* still a working (plain) solver */
		assert_int_equal(rt_solver_init(&s2, n, w, &err), 0);
		perturb(n, CX(p), x0, 0.1);
		memcpy(x1, x0, sizeof x1);
		memcpy(x2, x0, sizeof x2);
		assert_int_equal(rt_solver_solve(&s, d, x1, 30, 0, 0, &i1), 0);
		assert_int_equal(rt_solver_solve(&s2, d, x2, 30, 0, 0, &i2), 0);
		assert_same_solve(n, CX(x1), CX(x2), &i1, &i2);
		rt_solver_free(&s2);

		/* bad mu */
		const double badmu[] = {-0.1, NAN, INFINITY};
		for (int b = 0; b < 3; b++)
			assert_int_equal(rt_solver_precondition(&s, 1, badmu[b], &err),
			                 RT_ERR_INVALID);

		/* mu > 0: accepted */
		const double mu = 0.3;
		err.msg[0] = 0;
		int rc = rt_solver_precondition(&s, 1, mu, &err);
		if (rc)
			fail_msg("shape %d, mu %g: %s", shape, mu, err.msg);
		assert_non_null(s.minv);
		for (int u = 0; u < n; u++)
			for (int i = 0; i < 3; i++)
				a[u][i] = p[u][i] + 0.25 * (i + 1);
		rt_solver_set_anchor(&s, CX(a), mu);
		memcpy(x1, x0, sizeof x1);
		const double f0 = rt_stress(n, w, d, CX(x1), NULL) + anchor_term(n, CX(x1), CX(a), mu);
		assert_int_equal(rt_solver_solve(&s, d, x1, 5000, 1e-13, 0, &i1), 0);
		assert_true(all_finite(n, CX(x1)));
		assert_true(rt_stress(n, w, d, CX(x1), NULL) + anchor_term(n, CX(x1), CX(a), mu) <
		            f0);
		/* d is p's EDM, so a (p shifted) has objective 0 */
		double e = max_abs_diff(n, CX(x1), CX(a));
		if (e > 1e-6)
			fail_msg("shape %d: %g from the anchor (%d iterations)", shape, e,
			         i1.iterations);
		rt_solver_free(&s);
	}
	/* bad mu is rejected on a connected graph too, and leaves it off */
	for (int k = 0; k < np; k++)
		w[k] = urand(0.2, 2.0);
	{
		rt_solver s;
		rt_err err;
		const double badmu[] = {-0.1, -1e-300, NAN, INFINITY, -INFINITY};
		assert_int_equal(rt_solver_init(&s, n, w, &err), 0);
		for (int b = 0; b < 5; b++) {
			assert_int_equal(rt_solver_precondition(&s, 1, 0, &err), 0);
			err.msg[0] = 0;
			assert_int_equal(rt_solver_precondition(&s, 1, badmu[b], &err),
			                 RT_ERR_INVALID);
			assert_true(strlen(err.msg) > 0);
			assert_null(s.minv);
		}
		rt_solver_free(&s);
	}
	/* a connected graph with mu = 0 is accepted (control) */
	for (int k = 0; k < np; k++)
		w[k] = k == 0 ? 1.0 : 0; /* only (0,1) */
	for (int u = 1; u < n - 1; u++)
		w[rt_pair_index(n, u, u + 1)] = 1.0; /* a path 0-1-...-13 */
	/* ... at any reasonable weight scale (the stress is homogeneous in w;
	 * the path is the worst-connected tree) */
	const double scales[] = {1.0, 1e-8, 1e8};
	static double ws[PMAX];
	for (int sc = 0; sc < 3; sc++) {
		for (int k = 0; k < np; k++)
			ws[k] = w[k] * scales[sc];
		rt_solver s;
		rt_err err;
		assert_int_equal(rt_solver_init(&s, n, ws, &err), 0);
		int rc = rt_solver_precondition(&s, 1, 0, &err);
		if (rc)
			fail_msg("path graph, weights %g: %s", scales[sc], err.msg);
		rt_solver_free(&s);
	}
}

/* rt_solver_precondition(s, 0, 0, NULL) turns it off: from then on the
 * solver is a never-preconditioned one (frame by frame, bit for bit). */
static void test_precond_off(void **state)
{
	(void)state;
	static double x0[NMAX][3], x1[NMAX][3], x2[NMAX][3], w[PMAX], d[PMAX];
	for (int trial = 0; trial < 3; trial++) {
		const int n = 10 + 9 * trial, np = rt_npairs(n);
		rng_seed(180 + trial);
		for (int k = 0; k < np; k++) {
			w[k] = urand(0.1, 2.0);
			d[k] = urand(0.1, 2.5);
		}
		rand_pose(n, x0, 1.0);
		rt_solver s1, s2;
		rt_solve_info i1, i2;
		init_solver(&s1, n, w, 1, 0);
		memcpy(x1, x0, sizeof x1);
		/* a preconditioned history */
		assert_int_equal(rt_solver_solve(&s1, d, x1, 15, 0, 0, &i1), 0);
		assert_int_equal(rt_solver_precondition(&s1, 0, 0, NULL), 0);
		assert_null(s1.minv);
		init_solver(&s2, n, w, 0, 0);
		memcpy(x1, x0, sizeof x1);
		memcpy(x2, x0, sizeof x2);
		for (int frame = 0; frame < 5; frame++) {
			for (int k = 0; k < np; k++)
				d[k] *= urand(0.97, 1.03);
			assert_int_equal(rt_solver_solve(&s1, d, x1, 20, 0, 0, &i1), 0);
			assert_int_equal(rt_solver_solve(&s2, d, x2, 20, 0, 0, &i2), 0);
			assert_same_solve(n, CX(x1), CX(x2), &i1, &i2);
			assert_memory_equal(&s1.lambda, &s2.lambda, sizeof s1.lambda);
		}
		/* turning it off when off is fine */
		assert_int_equal(rt_solver_precondition(&s1, 0, 0, NULL), 0);
		assert_null(s1.minv);
		rt_solver_free(&s1);
		rt_solver_free(&s2);

		/* the first step when off again is the plain safe step, not the
		 * Guttman step: compare with a fresh plain solver from x0 */
		init_solver(&s1, n, w, 1, 0);
		assert_int_equal(rt_solver_precondition(&s1, 0, 0, NULL), 0);
		init_solver(&s2, n, w, 0, 0);
		memcpy(x1, x0, sizeof x1);
		memcpy(x2, x0, sizeof x2);
		assert_int_equal(rt_solver_solve(&s1, d, x1, 1, 0, 0, &i1), 0);
		assert_int_equal(rt_solver_solve(&s2, d, x2, 1, 0, 0, &i2), 0);
		assert_same_solve(n, CX(x1), CX(x2), &i1, &i2);
		rt_solver_free(&s1);
		rt_solver_free(&s2);
	}
}

/* ------------------------------------------------------------ instruction sets */

/* The instruction sets this CPU and build have, scalar first. */
static int isa_list(rt_solver_isa *out)
{
	const rt_solver_isa all[] = {RT_ISA_SCALAR, RT_ISA_AVX2, RT_ISA_AVX512};
	int k = 0;
	rt_solver s;
	static const double w1[1] = {1.0};
	assert_int_equal(rt_solver_init(&s, 2, w1, NULL), 0);
	for (int i = 0; i < 3; i++)
		if (rt_solver_set_isa(&s, all[i]) == 0)
			out[k++] = all[i];
	rt_solver_free(&s);
	return k;
}

/* Largest relative difference between the EDMs of two poses (the solution
 * of an unanchored problem is defined up to a rigid motion). */
static double edm_diff(int n, const double (*a)[3], const double (*b)[3])
{
	double e = 0;
	for (int u = 0; u < n; u++)
		for (int v = u + 1; v < n; v++) {
			const double ra = dist(a[u], a[v]), rb = dist(b[u], b[v]);
			e = fmax(e, fabs(ra - rb) / fmax(rb, 1e-12));
		}
	return e;
}

/* One problem on every instruction set: the same solution (to the
 * tolerance the solves converge to) as the portable kernels. */
static void isa_agree_tol(int n, const double *w, const double *d, const double (*x0)[3],
                          const double (*a)[3], double mu, int pre, double gtol, double ptol,
                          const char *what)
{
	static double xs[3][72][3];
	rt_solver_isa isas[3];
	const int ni = isa_list(isas);
	rt_solve_info info[3];
	double dd = 0;
	for (int k = 0; k < rt_npairs(n); k++)
		dd += w[k] * d[k] * d[k];
	for (int i = 0; i < ni; i++) {
		rt_solver s;
		assert_int_equal(rt_solver_init(&s, n, w, NULL), 0);
		assert_int_equal(rt_solver_set_isa(&s, isas[i]), 0);
		if (pre)
			assert_int_equal(rt_solver_precondition(&s, 1, mu, NULL), 0);
		if (a)
			rt_solver_set_anchor(&s, a, mu);
		memcpy(xs[i], x0, (size_t)n * sizeof *x0);
		assert_int_equal(rt_solver_solve(&s, d, xs[i], 5000, gtol, 0, &info[i]), 0);
		rt_solver_free(&s);
		assert_int_equal(info[i].converged, 1);
		assert_true(all_finite(n, CX(xs[i])));
	}
	for (int i = 1; i < ni; i++) {
		const double fs = rt_stress(n, w, d, CX(xs[0]), NULL),
		             fi = rt_stress(n, w, d, CX(xs[i]), NULL);
		const double e = a ? max_abs_diff(n, CX(xs[i]), CX(xs[0])) / pose_spread(n, x0)
		                   : edm_diff(n, CX(xs[i]), CX(xs[0]));
		print_message("%s n=%d %s vs scalar: %d vs %d iterations, stress %.3e relative, "
		              "poses %.2e apart\n",
		              what, n, rt_solver_isa_name(isas[i]), info[i].iterations,
		              info[0].iterations, fabs(fi - fs) / dd, e);
		if (!(fabs(fi - fs) <= 1e-9 * dd) || !(e <= ptol))
			fail_msg("%s n=%d: %s ends elsewhere: stress %.17g vs %.17g, poses %g apart",
			         what, n, rt_solver_isa_name(isas[i]), fi, fs, e);
	}
}

static void isa_agree(int n, const double *w, const double *d, const double (*x0)[3],
                      const double (*a)[3], double mu, int pre, double gtol, const char *what)
{
	isa_agree_tol(n, w, d, x0, a, mu, pre, gtol, 1e-5, what);
}

/* The same results from the portable kernels, AVX2 and AVX-512, plain
 * and preconditioned, anchored or not: exact distances (the global
 * minimum, any solver that converges finds it) and non-Euclidean ones
 * (a local minimum: the same one from the same start), stiff bone-like
 * pairs among soft ones as in the retargeter. */
static void test_isa_agree(void **state)
{
	(void)state;
	static double p[NMAX][3], x0[NMAX][3], a[NMAX][3], w[PMAX], d[PMAX];
	for (int trial = 0; trial < 4; trial++) {
		const int n = 12 + 9 * trial, np = rt_npairs(n); /* 12 .. 39 */
		rng_seed(200 + trial);
		rand_pose(n, p, 1.0);
		pose_edm(n, CX(p), d);
		for (int k = 0; k < np; k++)
			w[k] = k % 5 == 0 ? 100 * urand(0.5, 1.0) : urand(0.05, 1.0);
		perturb(n, CX(p), x0, 0.1 * pose_spread(n, CX(p)));
		isa_agree(n, w, d, CX(x0), NULL, 0, 0, 1e-9, "exact, plain");
		isa_agree(n, w, d, CX(x0), NULL, 0, 1, 1e-9, "exact, preconditioned");
		for (int k = 0; k < np; k++)
			d[k] *= urand(0.9, 1.1);
		isa_agree(n, w, d, CX(x0), NULL, 0, 1, 1e-8, "non-Euclidean, preconditioned");
		perturb(n, CX(p), a, 0.05);
		isa_agree(n, w, d, CX(x0), CX(a), 10, 1, 1e-8, "non-Euclidean, anchored");
		/* six decades between stiff and soft pairs: single precision
		 * cannot factor P, the AVX-512 path factors it in double */
		pose_edm(n, CX(p), d);
		for (int k = 0; k < np; k++)
			w[k] = k % 9 == 0 ? 1e4 : urand(0.001, 0.01);
		/* (the soft pairs are weakly determined: poses agree to 1e-5) */
		isa_agree_tol(n, w, d, CX(x0), NULL, 0, 1, 1e-9, 1e-4, "exact, stiff and soft");
	}
}

/* More points than RT_SOLVER_GN_MAX: the Laplacian preconditioner. It
 * recovers an exact EDM, on every instruction set. */
static void test_laplacian_large(void **state)
{
	(void)state;
	enum { N = RT_SOLVER_GN_MAX + 8, P = N * (N - 1) / 2 };
	static double p[N][3], x0[N][3], x[N][3], w[P], d[P];
	rng_seed(210);
	rand_pose(N, p, 1.0);
	pose_edm(N, CX(p), d);
	for (int k = 0; k < P; k++)
		w[k] = urand(0.1, 2.0);
	perturb(N, CX(p), x0, 0.1 * pose_spread(N, CX(p)));
	rt_solver s;
	rt_solve_info info;
	init_solver(&s, N, w, 1, 0);
	assert_int_equal(s.pre_kind, 2);
	memcpy(x, x0, sizeof x);
	assert_int_equal(rt_solver_solve(&s, d, x, 2000, 1e-10, 0, &info), 0);
	rt_solver_free(&s);
	assert_int_equal(info.converged, 1);
	const double e = edm_rel_err(N, CX(x), d);
	print_message("n=%d (Laplacian): %d iterations, relative distance error %.2e\n", N,
	              info.iterations, e);
	assert_true(e <= 1e-6);
	isa_agree(N, w, d, CX(x0), NULL, 0, 1, 1e-9, "Laplacian");
}

/* When the preconditioner is rebuilt (rt_solver.h): at the first solve;
 * not again from the same pose, nor after a rotation by less than
 * pre_turn, nor after weights moved less than pre_tol; again after
 * rt_solver_forget, a rotation by 25 degrees, a point's weights doubled;
 * always with pre_turn = 0 or (on a weight change) pre_tol = 0. On every
 * instruction set (the AVX-512 path takes the turn test in its first
 * evaluation). */
static void test_precond_rebuilds(void **state)
{
	(void)state;
	static double p[NMAX][3], x0[NMAX][3], xr[NMAX][3], x[NMAX][3], w[PMAX], w2[PMAX],
	    d[PMAX];
	const int n = 20, np = rt_npairs(n);
	rt_solver_isa isas[3];
	const int ni = isa_list(isas);
	rng_seed(220);
	rand_pose(n, p, 1.0);
	pose_edm(n, CX(p), d);
	for (int k = 0; k < np; k++)
		w[k] = urand(0.2, 2.0);
	perturb(n, CX(p), x0, 0.05);
	for (int i = 0; i < ni; i++) {
		rt_solver s;
		rt_solve_info info;
		init_solver(&s, n, w, 1, 0.5);
		assert_int_equal(rt_solver_set_isa(&s, isas[i]), 0);
		s.pre_tol = 0.25;
		assert_true(s.pre_turn == rt_solver_pre_turn_default(n));
#define SOLVE_FROM(X_, expect)                                                             \
	do {                                                                                \
		memcpy(x, (X_), sizeof x);                                                  \
		assert_int_equal(rt_solver_solve(&s, d, x, 3, 0, 0, &info), 0);             \
		if (info.rebuilds != (expect))                                              \
			fail_msg("%s, line %d: %d rebuilds, expected %d",                   \
			         rt_solver_isa_name(isas[i]), __LINE__, info.rebuilds, (expect)); \
	} while (0)
		SOLVE_FROM(x0, 1);
		SOLVE_FROM(x0, 0);
		rt_solver_forget(&s);
		SOLVE_FROM(x0, 1);
		/* rotations about z: sin^2 of the angle is the turn of every
		 * pair not along z */
		for (int deg = 1; deg <= 25; deg += 24) {
			const double c = cos(deg * M_PI / 180), sn = sin(deg * M_PI / 180);
			for (int u = 0; u < n; u++) {
				xr[u][0] = c * x0[u][0] - sn * x0[u][1];
				xr[u][1] = sn * x0[u][0] + c * x0[u][1];
				xr[u][2] = x0[u][2];
			}
			SOLVE_FROM(xr, deg > 1);
			SOLVE_FROM(x0, deg > 1); /* back: rebuilt again after the big one */
		}
		/* weights: 10% everywhere: kept; point 3's pairs doubled: rebuilt */
		for (int k = 0; k < np; k++)
			w2[k] = 1.1 * w[k];
		assert_int_equal(rt_solver_set_weights(&s, w2), 0);
		SOLVE_FROM(x0, 0);
		for (int v = 0; v < n; v++)
			if (v != 3)
				w2[rt_pair_index(n, v < 3 ? v : 3, v < 3 ? 3 : v)] *= 2;
		assert_int_equal(rt_solver_set_weights(&s, w2), 0);
		SOLVE_FROM(x0, 1);
		SOLVE_FROM(x0, 0);
		/* the switches */
		s.pre_turn = 0;
		SOLVE_FROM(x0, 1);
		SOLVE_FROM(x0, 1);
		s.pre_turn = rt_solver_pre_turn_default(n);
		s.pre_tol = 0;
		assert_int_equal(rt_solver_set_weights(&s, w2), 0);
		SOLVE_FROM(x0, 1);
		SOLVE_FROM(x0, 0);
#undef SOLVE_FROM
		rt_solver_free(&s);
	}
}

/* The distance-sensor input's weights: bones (a chain) always, a few
 * measured pairs that drop out and come back from frame to frame, every
 * other pair 0; anchored (the preconditioner built for mu > 0, so a
 * momentarily disconnected graph is fine). Every frame is accepted, stays
 * finite and does not raise the objective. (A weak pair dropping out next
 * to stiff bones moves its points' weighted degree by far less than
 * pre_tol: the preconditioner is kept.) */
static void test_sparse_weights(void **state)
{
	(void)state;
	static double p[NMAX][3], x[NMAX][3], a[NMAX][3], w[PMAX], d[PMAX];
	const int n = 24, np = rt_npairs(n), nmeas = 12;
	int meas[12][2];
	rng_seed(230);
	rand_pose(n, p, 1.0);
	pose_edm(n, CX(p), d);
	for (int m = 0; m < nmeas; m++) {
		meas[m][0] = (int)(rng_next() % (uint64_t)(n - 2));
		meas[m][1] = meas[m][0] + 2 + (int)(rng_next() % (uint64_t)(n - meas[m][0] - 2));
	}
	rt_solver_isa isas[3];
	const int ni = isa_list(isas);
	for (int i = 0; i < ni; i++) {
		fill(np, w, 0);
		for (int u = 0; u + 1 < n; u++)
			w[rt_pair_index(n, u, u + 1)] = 100;
		rt_solver s;
		init_solver(&s, n, w, 1, 10);
		assert_int_equal(rt_solver_set_isa(&s, isas[i]), 0);
		s.pre_tol = 0.25;
		perturb(n, CX(p), x, 0.1);
		int drops = 0, drop_rebuilds = 0;
		for (int frame = 0; frame < 40; frame++) {
			int dropped = 0;
			for (int m = 0; m < nmeas; m++) {
				const int k = rt_pair_index(n, meas[m][0], meas[m][1]);
				const int on = (frame + m) % 5 != 0;
				dropped |= w[k] > 0 && !on;
				w[k] = on ? urand(0.5, 1.0) : 0;
			}
			assert_int_equal(rt_solver_set_weights(&s, w), 0);
			memcpy(a, x, sizeof a);
			rt_solver_set_anchor(&s, CX(a), 10);
			const double f0 = rt_stress(n, w, d, CX(x), NULL);
			rt_solve_info info;
			assert_int_equal(rt_solver_solve(&s, d, x, 10, 1e-6, 0, &info), 0);
			assert_true(all_finite(n, CX(x)));
			assert_true(rt_stress(n, w, d, CX(x), NULL) + anchor_term(n, CX(x), CX(a), 10) <=
			            f0 * (1 + 1e-6) + 1e-12);
			drops += dropped;
			drop_rebuilds += dropped && info.rebuilds > 0;
		}
		print_message("%s: %d frames with a pair dropping out, %d rebuilt\n",
		              rt_solver_isa_name(isas[i]), drops, drop_rebuilds);
		assert_true(drops > 0);
		rt_solver_free(&s);
	}
}

/* rt_solver_isa_best / _name / _set_isa. */
static void test_isa_api(void **state)
{
	(void)state;
	assert_string_equal(rt_solver_isa_name(RT_ISA_SCALAR), "scalar");
	assert_string_equal(rt_solver_isa_name(RT_ISA_AVX2), "avx2");
	assert_string_equal(rt_solver_isa_name(RT_ISA_AVX512), "avx512");
	assert_string_equal(rt_solver_isa_name((rt_solver_isa)7), "unknown");
	static const double w[3] = {1, 1, 1};
	rt_solver s;
	assert_int_equal(rt_solver_init(&s, 3, w, NULL), 0);
	assert_int_equal(s.isa, rt_solver_isa_best());
	assert_int_equal(rt_solver_set_isa(&s, (rt_solver_isa)7), RT_ERR_INVALID);
	assert_int_equal(rt_solver_set_isa(&s, RT_ISA_SCALAR), 0);
	assert_int_equal(s.isa, RT_ISA_SCALAR);
	assert_int_equal(rt_solver_set_isa(&s, rt_solver_isa_best()), 0);
	assert_int_equal(rt_solver_set_isa(NULL, RT_ISA_SCALAR), RT_ERR_INVALID);
	print_message("best instruction set here: %s\n", rt_solver_isa_name(rt_solver_isa_best()));
	rt_solver_free(&s);

	/* RETARGETD_ISA picks the kernels rt_solver_init starts with */
	static const struct {
		const char *env;
		rt_solver_isa want;
	} envs[] = {{"scalar", RT_ISA_SCALAR}, {"avx2", RT_ISA_AVX2}, {"avx512", RT_ISA_AVX512},
		    {"sse9", (rt_solver_isa)-1}, {"", (rt_solver_isa)-1}};
	for (size_t i = 0; i < sizeof envs / sizeof envs[0]; i++) {
		setenv("RETARGETD_ISA", envs[i].env, 1);
		rt_solver_isa want = envs[i].want;
		if ((int)want < 0 || want > rt_solver_isa_best())
			want = rt_solver_isa_best(); /* unknown, or not on this CPU */
		assert_int_equal(rt_solver_isa_default(), want);
		assert_int_equal(rt_solver_init(&s, 3, w, NULL), 0);
		assert_int_equal(s.isa, want);
		rt_solver_free(&s);
	}
	unsetenv("RETARGETD_ISA");
	assert_int_equal(rt_solver_isa_default(), rt_solver_isa_best());
}

int main(void)
{
	const struct CMUnitTest tests[] = {
	    cmocka_unit_test(test_pair_index_order),
	    cmocka_unit_test(test_stress_gradient_fd),
	    cmocka_unit_test(test_solve_zero_iters),
	    cmocka_unit_test(test_solve_first_step_gradient),
	    cmocka_unit_test(test_stop_test),
	    cmocka_unit_test(test_line_search_replay),
	    cmocka_unit_test(test_recover_edm_20),
	    cmocka_unit_test(test_recover_edm_31),
	    cmocka_unit_test(test_stress_never_increases),
	    cmocka_unit_test(test_deadline),
	    cmocka_unit_test(test_invalid),
	    cmocka_unit_test(test_coincident_points),
	    cmocka_unit_test(test_degenerate),
	    cmocka_unit_test(test_negative_curvature),
	    cmocka_unit_test(test_precond_recover_edm_20),
	    cmocka_unit_test(test_precond_recover_edm_31),
	    cmocka_unit_test(test_anchor_zero_iters),
	    cmocka_unit_test(test_anchor_line_search_replay),
	    cmocka_unit_test(test_anchor_translation),
	    cmocka_unit_test(test_precond_first_step),
	    cmocka_unit_test(test_precond_stop_test),
	    cmocka_unit_test(test_precond_line_search),
	    cmocka_unit_test(test_set_weights),
	    cmocka_unit_test(test_precond_disconnected),
	    cmocka_unit_test(test_precond_off),
	    cmocka_unit_test(test_isa_api),
	    cmocka_unit_test(test_isa_agree),
	    cmocka_unit_test(test_laplacian_large),
	    cmocka_unit_test(test_precond_rebuilds),
	    cmocka_unit_test(test_sparse_weights),
	};
	return cmocka_run_group_tests(tests, NULL, NULL);
}
