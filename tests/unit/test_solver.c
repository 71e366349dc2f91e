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
	};
	return cmocka_run_group_tests(tests, NULL, NULL);
}
