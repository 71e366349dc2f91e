/* retargetd core: the distance-geometry solver (see rt_solver.h).
 *
 * Plain method (the paper's). x_{k+1} = x_k + t_k d_k, d_k = -lambda_k g_k,
 * where lambda_k is the spectral (Barzilai-Borwein) step s^T s / s^T y of
 * the previous iteration (Glunt-Hayden-Raydan 1993), clamped to
 * [RT_SPG_LAMBDA_MIN, RT_SPG_LAMBDA_MAX] / wscale, and t_k comes from the
 * Zhang-Hager (2004) nonmonotone Armijo search: accept t once
 *
 *	f(x + t d) <= C_k + delta t g^T d,
 *
 * backtracking by safeguarded quadratic interpolation (t in [0.1 t, 0.5 t]);
 * then Q_{k+1} = eta Q_k + 1, C_{k+1} = (eta Q_k C_k + f_{k+1}) / Q_{k+1}.
 *
 * The safe step. Write f = sum w r^2 - 2 sum w d r + const: a quadratic
 * whose Hessian 2 L (L the weighted graph Laplacian, times I3) has norm at
 * most 4 wscale, plus a concave part (d >= 0). Hence s^T y <= 4 wscale s^T s
 * along any step, every BB step is >= 1 / (4 wscale), and the step
 * 1 / (4 wscale) always passes the Armijo test (f decreases by at least
 * t |g|^2 / 2). It is the first step ever taken; after that the step is
 * kept across calls (s->lambda) so the next frame starts with the last
 * spectral step. When s^T y <= 0 (negative curvature along s, or a
 * degenerate step) the previous spectral step is kept; it is within the
 * safeguards and the line search bounds what it can cost.
 *
 * Preconditioned method (ours). The stiff pairs (bones weigh 100x, contacts
 * up to 101x) make the stress badly conditioned, and the stiffness is
 * directional: a bone resists stretching, not turning. The weighted
 * Laplacian (isotropic, what SMACOF and the previous version of this solver
 * used) treats a turning bone as if it were being stretched, so the
 * preconditioned gradient crawls along exactly the motions retargeting is
 * about. P (rt_solver.h) is the Gauss-Newton matrix instead: per pair
 * w e e^T, stiff along the pair only, plus 0.3% of it across. Measured on
 * the real retargeter's problems (retarget-bench, CMU 13_29, exactly eq. 5,
 * iterations to a median excess of 1e-3): the spectral gradient with the
 * Laplacian 58, L-BFGS with the Laplacian 31, L-BFGS with P 4.
 *
 * L-BFGS (Nocedal 1980) two-loop recursion with H0 = gamma P^-1. P^-1 is
 * applied once per iteration, to the new gradient (z = P^-1 g, which the
 * stop test needs anyway); each stored pair keeps P^-1 y = z_{k+1} - z_k,
 * so H0 q in the recursion is a combination of stored vectors and gamma =
 * s^T y / y^T P^-1 y costs a dot product. The two loops are fused so that
 * each pass over the vectors also takes the next dot product. Every solve
 * starts afresh (memory kept across frames found other, higher minima;
 * gamma kept across frames needed more iterations than the Gauss-Newton
 * step 1/2).
 *
 * P depends on the pose, so it is rebuilt (3n x 3n: P = U^T U, V = U^-1,
 * P^-1 = V V^T, applied as two triangular products) only when the pairs
 * have turned enough since the last build, when the weights moved
 * (pre_tol), and inside long solves (first frames, cuts) once the iterate
 * has turned away from the build pose.
 *
 * Layout. Positions and gradients are kept as structure-of-arrays blocks
 * (x[], y[], z[], each padded to RT_SOLVER_PAD doubles) so that the inner
 * loop over v > u of a pair row reads and writes contiguous memory.
 * Padding entries stay zero.
 *
 * Kernels (rt_solver.h, rt_solver_isa), each instruction set's in a file of
 * its own behind one dispatch table (rt_solver_kernels.h): rt_kernels_scalar.c,
 * rt_kernels_avx2.c, rt_kernels_avx512.c. Portable: double precision, the
 * stress + gradient pass (and the stress-only pass of line-search trials)
 * over upper-triangle rows. AVX2: the same four pairs a step. AVX-512, the
 * plain method and the end of a preconditioned solve: eight pairs a step,
 * 1/r from the 14-bit reciprocal square root and two Newton steps (the
 * exact sqrt and divide bound the pass otherwise). AVX-512, the start of a
 * preconditioned solve: single precision over "rotation tiles" of 16 x 16
 * pairs (no horizontal sums, no partial rows), P factored and applied in
 * single precision; it ends when single precision stops resolving the
 * progress (RT_F32_SWITCH). The small vector algebra (quasi-Newton
 * updates, the anchor term) uses eight-lane GNU C vectors, element-wise:
 * the same bits on every instruction set.
 */
#include "rt_solver.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "rt_math.h"
#include "rt_solver_kernels.h"

#define RT_SPG_DELTA         1e-4 /* Armijo sufficient-decrease constant */
#define RT_SPG_ETA           0.85 /* Zhang-Hager averaging weight */
#define RT_SPG_SIGMA1        0.1  /* backtracking: t_new in [SIGMA1 t, SIGMA2 t] */
#define RT_SPG_SIGMA2        0.5
#define RT_SPG_MAX_BACKTRACK 20

/* Inside one solve the iterate is checked for having turned away from the
 * preconditioner's pose after this many iterations, then after twice as
 * many, and so on; it is rebuilt there when the turn reaches
 * RT_PRE_TURN_MID x pre_turn (a rebuild in mid-solve also discards the
 * quasi-Newton pairs: measured on first frames and on the distance
 * input's noisy solves, rebuilding at 1x took longer than at 16x). */
#define RT_PRE_CHECK_FIRST 8
#define RT_PRE_TURN_MID    16

#define RT_SOLVER_MAX_N 46340 /* rt_npairs(n) fits an int */

/* Workspace blocks of 3 np doubles: positions (rotating roles), gradients,
 * preconditioned gradients, the anchor, two-loop scratch and direction,
 * then the quasi-Newton pairs (s, y, P^-1 y). */
enum { BLK_P0, BLK_P1, BLK_P2, BLK_G, BLK_H, BLK_ZG, BLK_ZH, BLK_A, BLK_Q, BLK_D, BLK_MEM };
#define RT_SOLVER_NBLOCKS (BLK_MEM + 3 * RT_SOLVER_LBFGS_M)

/* The next trial step of a backtracking line search: the minimiser of the
 * quadratic through f, f'(0) = gd < 0 and f(t) = ft, safeguarded to
 * [SIGMA1 t, SIGMA2 t]. A failed trial has ft > f + delta t gd > f + t gd,
 * so the denominator is positive unless ft is not finite (then, or on a
 * rounding accident, it cuts hardest). */
static double backtrack(double t, double f, double ft, double gd)
{
	const double den = 2 * (ft - f - t * gd);
	double tq = den > 0 ? -gd * t * t / den : RT_SPG_SIGMA1 * t;
	if (!(tq >= RT_SPG_SIGMA1 * t))
		tq = RT_SPG_SIGMA1 * t;
	else if (tq > RT_SPG_SIGMA2 * t)
		tq = RT_SPG_SIGMA2 * t;
	return tq;
}

int64_t rt_now_ns(void)
{
	struct timespec ts;
	clock_gettime(CLOCK_MONOTONIC, &ts);
	return (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec;
}

double rt_stress(int n, const double *w, const double *d, const double (*x)[3], double (*g)[3])
{
	double f = 0;
	int k = 0;

	if (g)
		memset(g, 0, (size_t)n * sizeof *g);
	for (int u = 0; u < n; u++) {
		for (int v = u + 1; v < n; v++, k++) {
			double e[3];
			rt_v3sub(e, x[u], x[v]);
			double r = sqrt(rt_v3dot(e, e));
			double res = r - d[k];
			f += w[k] * res * res;
			if (g && r > 0) {
				double c = 2 * w[k] * res / r;
				for (int i = 0; i < 3; i++) {
					g[u][i] += c * e[i];
					g[v][i] -= c * e[i];
				}
			}
		}
	}
	return f;
}

static int cpu_has(rt_solver_isa isa)
{
	const rt_solver_kernels *k = rt_solver_kernels_for(isa);
	return k && k->cpu_has();
}

/* The table of s's instruction set (set by rt_solver_init and
 * rt_solver_set_isa, both of which check it is there). */
static inline const rt_solver_kernels *kern(const rt_solver *s)
{
	return rt_solver_kernels_for(s->isa);
}

/* The compiled-in table whose single-precision phase needs s->f32 and
 * s->pre_f (allocated whether or not the CPU has it, so that
 * rt_solver_set_isa can switch), or NULL. */
static const rt_solver_kernels *f32_kernels(void)
{
	for (int i = RT_ISA_AVX512; i >= RT_ISA_SCALAR; i--) {
		const rt_solver_kernels *k = rt_solver_kernels_for(i);
		if (k && k->f32_bytes)
			return k;
	}
	return NULL;
}

rt_solver_isa rt_solver_isa_best(void)
{
	if (cpu_has(RT_ISA_AVX512))
		return RT_ISA_AVX512;
	if (cpu_has(RT_ISA_AVX2))
		return RT_ISA_AVX2;
	return RT_ISA_SCALAR;
}

rt_solver_isa rt_solver_isa_default(void)
{
	static const char *const names[] = {"scalar", "avx2", "avx512"};
	const rt_solver_isa best = rt_solver_isa_best();
	const char *e = getenv("RETARGETD_ISA");
	if (!e || !*e)
		return best;
	for (int i = 0; i < 3; i++)
		if (!strcmp(e, names[i]))
			/* never above what the CPU has: a lower one is honoured */
			return (rt_solver_isa)i <= best ? (rt_solver_isa)i : best;
	return best;
}

const char *rt_solver_isa_name(rt_solver_isa isa)
{
	switch (isa) {
	case RT_ISA_SCALAR:
		return "scalar";
	case RT_ISA_AVX2:
		return "avx2";
	case RT_ISA_AVX512:
		return "avx512";
	}
	return "unknown";
}

int rt_solver_set_isa(rt_solver *s, rt_solver_isa isa)
{
	if (!s || (isa != RT_ISA_SCALAR && isa != RT_ISA_AVX2 && isa != RT_ISA_AVX512) ||
	    !cpu_has(isa))
		return RT_ERR_INVALID;
	/* the AVX-512 path keeps the preconditioner in its own form */
	if ((isa == RT_ISA_AVX512) != (s->isa == RT_ISA_AVX512) && s->pre_kind == 1)
		s->pre_state = 0;
	s->isa = isa;
	return 0;
}


/* The optional anchor term mu sum_u |x_u - a_u|^2 (rt_solver_set_anchor),
 * added to a stress (and gradient) computed by the kernels above. Over
 * whole blocks (the padding of p and a is zero). */
RT_INLINE double anchor_fg(int n, int np, double mu, const double *restrict a,
                           const double *restrict p, double *restrict g)
{
	v8d acc = {0};
	(void)n;
	for (int i = 0; i < 3 * np; i += 8) {
		const v8d e = ld8(p + i) - ld8(a + i);
		acc += e * e;
		if (g)
			st8(g + i, ld8(g + i) + (2 * mu) * e);
	}
	return mu * hsum8(acc);
}

/* The bend-side terms (rt_solver_set_sides), added like the anchor: one
 * pass over at most RT_SOLVER_MAX_SIDES hinges, in double precision. */
static double sides_fg(const rt_solver *s, int np, const double *restrict p,
                       double *restrict g)
{
	double f = 0;
	for (int i = 0; i < s->nsides; i++) {
		const rt_side *h = &s->sides[i];
		const double ca = -(1 - h->lam), cc = -h->lam;
		double off = 0;
		for (int c = 0; c < 3; c++)
			off += h->e[c] * (p[c * np + h->b] + ca * p[c * np + h->a] +
			                  cc * p[c * np + h->c]);
		const double v = h->margin - off;
		if (!(v > 0))
			continue;
		f += h->k * v * v;
		if (g)
			for (int c = 0; c < 3; c++) {
				const double q = -2 * h->k * v * h->e[c];
				g[c * np + h->b] += q;
				g[c * np + h->a] += ca * q;
				g[c * np + h->c] += cc * q;
			}
	}
	return f;
}

/* ------------------------------------------------------------ small algebra
 *
 * Over whole blocks (nb a multiple of RT_SOLVER_PAD), eight lanes; sums
 * keep eight partial sums, lane k adding elements k, k + 8, ..., combined
 * in a fixed order. */
RT_INLINE double dot_blocks(int nb, const double *restrict a, const double *restrict b)
{
	v8d acc = {0};
	for (int i = 0; i < nb; i += RT_SOLVER_PAD)
		acc += ld8(a + i) * ld8(b + i);
	return hsum8(acc);
}

/* o = a + t b */
RT_INLINE void axpy_blocks(int nb, double *restrict o, const double *restrict a, double t,
                           const double *restrict b)
{
	for (int i = 0; i < nb; i += RT_SOLVER_PAD)
		st8(o + i, ld8(a + i) + t * ld8(b + i));
}

/* max_u |z_u|^2 (padding is zero) */
RT_INLINE double max_point2(int n, int np, const double *restrict z)
{
	v8d mx = {0};
	(void)n;
	for (int u = 0; u < np; u += RT_SOLVER_PAD) {
		const v8d x = ld8(z + u), y = ld8(z + np + u), w = ld8(z + 2 * np + u);
		const v8d a = x * x + y * y + w * w;
		const v8l gt = a > mx;
		mx = (v8d)(((v8l)a & gt) | ((v8l)mx & ~gt));
	}
	double m = 0;
	for (int l = 0; l < RT_SOLVER_PAD; l++)
		m = mx[l] > m ? mx[l] : m;
	return m;
}

/* The L-BFGS two-loop recursion, fused: D = H g with H0 = gamma P^-1
 * and z = P^-1 g, each pass updating the vectors and taking the dot
 * product the next step needs. Pair j (0 newest .. cnt - 1 oldest) is ring
 * slot (head - 1 - j) mod M; sg = s_newest^T g (from the step that made
 * it). Returns g^T D. */
#define QN_RING(j) ((head - 1 - (j) + 2 * RT_SOLVER_LBFGS_M) % RT_SOLVER_LBFGS_M)

/* q -= a y, d -= a z, returns v^T (d if dot_d, else q) */
RT_INLINE double qn_pass1(int nb, double a, double *restrict q, double *restrict d,
                          const double *restrict y, const double *restrict z,
                          const double *restrict v, int dot_d)
{
	v8d acc = {0};
	for (int e = 0; e < nb; e += RT_SOLVER_PAD) {
		const v8d qn = ld8(q + e) - a * ld8(y + e), dn = ld8(d + e) - a * ld8(z + e);
		st8(q + e, qn);
		st8(d + e, dn);
		acc += ld8(v + e) * (dot_d ? dn : qn);
	}
	return hsum8(acc);
}

/* d = sc d + c s, returns v^T d */
RT_INLINE double qn_pass2(int nb, double sc, double c, double *restrict d,
                          const double *restrict s, const double *restrict v)
{
	v8d acc = {0};
	for (int e = 0; e < nb; e += RT_SOLVER_PAD) {
		const v8d dn = sc * ld8(d + e) + c * ld8(s + e);
		st8(d + e, dn);
		acc += ld8(v + e) * dn;
	}
	return hsum8(acc);
}

RT_INLINE double qn_direction(int nb, int cnt, int head, double gamma, double sg,
                              const double *restrict G, const double *restrict ZG,
                              double *restrict Qv, double *restrict D, double *const *Sm,
                              double *const *Ym, double *const *Zm, const double *rho,
                              double *alpha)
{
	memcpy(D, ZG, sizeof(double) * (size_t)nb);
	if (cnt == 0)
		return qn_pass2(nb, gamma, 0.0, D, ZG, G);
	memcpy(Qv, G, sizeof(double) * (size_t)nb);
	/* first loop, newest to oldest: alpha_i = rho_i s_i^T q, q -= alpha_i
	 * y_i, z -= alpha_i P^-1 y_i (z in D); the last pass also takes
	 * y_oldest^T z for the second loop */
	double a = rho[QN_RING(0)] * sg;
	for (int j = 0; j < cnt; j++) {
		const int i = QN_RING(j), last = j == cnt - 1;
		alpha[i] = a;
		const double dt = qn_pass1(nb, a, Qv, D, Ym[i], Zm[i], last ? Ym[i] : Sm[QN_RING(j + 1)],
		                           last);
		a = last ? dt : rho[QN_RING(j + 1)] * dt;
	}
	/* second loop, oldest to newest: D = gamma D first, then D += (alpha_i
	 * - beta_i) s_i, beta_i = rho_i y_i^T D; each pass takes the next y^T D,
	 * the last one g^T D */
	double ytd = gamma * a; /* y_oldest^T (gamma D) */
	double sc = gamma;
	for (int j = cnt - 1; j >= 0; j--) {
		const int i = QN_RING(j);
		ytd = qn_pass2(nb, sc, alpha[i] - rho[i] * ytd, D, Sm[i], j > 0 ? Ym[QN_RING(j - 1)] : G);
		sc = 1;
	}
	return ytd;
}

/* After a step: s = T - X, y = H - G, P^-1 y = ZH - ZG into the ring slot;
 * returns s^T y, y^T P^-1 y and s^T H (the next first-loop product). */
RT_INLINE void qn_pair(int nb, const double *restrict T, const double *restrict X,
                       const double *restrict H, const double *restrict G,
                       const double *restrict ZH, const double *restrict ZG, double *restrict Sn,
                       double *restrict Yn, double *restrict Zn, double *sy, double *yzy,
                       double *sh)
{
	v8d a1 = {0}, a2 = {0}, a3 = {0};
	for (int e = 0; e < nb; e += RT_SOLVER_PAD) {
		const v8d h = ld8(H + e), sv = ld8(T + e) - ld8(X + e), yv = h - ld8(G + e),
		          zv = ld8(ZH + e) - ld8(ZG + e);
		st8(Sn + e, sv);
		st8(Yn + e, yv);
		st8(Zn + e, zv);
		a1 += sv * yv;
		a2 += yv * zv;
		a3 += sv * h;
	}
	*sy = hsum8(a1);
	*yzy = hsum8(a2);
	*sh = hsum8(a3);
}

/* Scratch of the preconditioner (s->pre_scratch), in doubles. */
static size_t pre_scratch_len(int n, int kind)
{
	if (kind == PRE_GN)
		return 12 * (size_t)n + 4 * 3 * (size_t)n; /* gn_build tmp; r, acc; gc, t */
	return (size_t)n * n + (size_t)n;
}

/* (Re)build the preconditioner at the SoA pose p from the current
 * weights. Should rounding make P look singular (it is positive definite
 * whenever the weighted pair graph is connected or mu > 0, which
 * rt_solver_set_weights checks), the isotropic part is raised to the
 * weights themselves (P >= the Laplacian); failing that, the solve runs
 * unpreconditioned (pre_state 2: P = 4 wscale I). */
static void pre_build(rt_solver *s, const double *p)
{
	const rt_solver_kernels *k = kern(s);
	if (k->pre_build(s, p, RT_SOLVER_GN_ISO) && (s->pre_kind != PRE_GN || k->pre_build(s, p, 1.0)))
		s->pre_state = 2;
	else
		s->pre_state = 1;
	memcpy(s->pre_w, s->w, sizeof(double) * (size_t)s->npairs);
}

/* ------------------------------------------------------------ setup */

/* wscale: the largest weighted degree sum_v w_uv. */
static double max_degree(int n, const double *w)
{
	double deg[RT_SOLVER_DEG_MAX];
	double wscale = 0;
	if (n > RT_SOLVER_DEG_MAX) { /* big problems: O(n^2) scan per row */
		for (int u = 0; u < n; u++) {
			double sum = 0;
			for (int v = 0; v < n; v++)
				if (v != u)
					sum += w[u < v ? rt_pair_index(n, u, v)
					               : rt_pair_index(n, v, u)];
			wscale = sum > wscale ? sum : wscale;
		}
		return wscale;
	}
	for (int u = 0; u < n; u++)
		deg[u] = 0;
	for (int u = 0, k = 0; u < n; u++)
		for (int v = u + 1; v < n; v++, k++) {
			deg[u] += w[k];
			deg[v] += w[k];
		}
	for (int u = 0; u < n; u++)
		wscale = deg[u] > wscale ? deg[u] : wscale;
	return wscale;
}

/* Is the graph of the pairs with w > 0 connected? O(pairs); all weights
 * positive (the position input's case) answers at once. */
static int connected(int n, const double *w)
{
	const int npairs = rt_npairs(n);
	int k = 0;
	while (k < npairs && w[k] > 0)
		k++;
	if (k == npairs)
		return 1;
	/* grow the component of point 0: a point joins when a pair to a member
	 * has weight; repeat until nothing joins (a few sweeps in practice) */
	unsigned char in[RT_SOLVER_MAX_N > 4096 ? 4096 : RT_SOLVER_MAX_N];
	if (n > (int)sizeof in)
		return 1; /* not checked: the build will tell */
	memset(in, 0, (size_t)n);
	in[0] = 1;
	int count = 1, grew = 1;
	while (grew && count < n) {
		grew = 0;
		for (int u = 0, kk = 0; u < n; u++)
			for (int v = u + 1; v < n; v++, kk++)
				if (w[kk] > 0 && in[u] != in[v]) {
					in[u] = in[v] = 1;
					count++;
					grew = 1;
				}
	}
	return count == n;
}

int rt_solver_set_weights(rt_solver *s, const double *w)
{
	if (!s || !w)
		return RT_ERR_INVALID;
	const int ask = s->minv && s->pre_state != 0 && s->pre_tol > 0;
	rt_wscan sc;
	if (s->n > RT_SOLVER_DEG_MAX) {
		sc.bad = sc.zero = sc.moved = 0;
		sc.wscale = 0;
		for (int k = 0; k < s->npairs; k++) {
			sc.bad |= !(isfinite(w[k]) && w[k] >= 0);
			sc.zero |= w[k] == 0;
			if (ask)
				sc.moved |= !(fabs(w[k] - s->pre_w[k]) <= s->pre_tol * s->pre_w[k]);
		}
		if (!sc.bad)
			sc.wscale = max_degree(s->n, w);
	}
	else
		kern(s)->weights_scan(s->n, w, ask ? s->pre_w : NULL, s->pre_tol, &sc);
	if (sc.bad)
		return RT_ERR_INVALID;
	if (s->minv && !(s->mu_pre > 0) && sc.zero && !connected(s->n, w))
		return RT_ERR_INVALID;
	s->w = w;
	s->wscale = sc.wscale;
	s->f32_w = 0;
	/* the preconditioner need not be exact: it is kept while no weight has
	 * moved more than pre_tol from the ones it was built with (the line
	 * search covers the difference); pre_tol 0: rebuilt at every change */
	if (s->minv && s->pre_state != 0 && (s->pre_tol <= 0 || sc.moved))
		s->pre_state = 0;
	return 0;
}

void rt_solver_set_anchor(rt_solver *s, const double (*a)[3], double mu)
{
	const int n = s->n, np = pad_n(n);
	if (!a || !(mu > 0) || !isfinite(mu)) {
		s->mu = 0;
		return;
	}
	double *A = s->ws + BLK_A * 3 * np;
	for (int u = 0; u < n; u++)
		for (int c = 0; c < 3; c++)
			A[c * np + u] = a[u][c];
	s->mu = mu;
}

int rt_solver_set_sides(rt_solver *s, const rt_side *sides, int n)
{
	if (n < 0 || n > RT_SOLVER_MAX_SIDES || (n > 0 && !sides))
		return RT_ERR_INVALID;
	for (int i = 0; i < n; i++) {
		const rt_side *h = &sides[i];
		if (h->a < 0 || h->a >= s->n || h->b < 0 || h->b >= s->n || h->c < 0 ||
		    h->c >= s->n || !isfinite(h->lam) || !isfinite(h->margin) || !isfinite(h->k) ||
		    h->k < 0 || !isfinite(h->e[0]) || !isfinite(h->e[1]) || !isfinite(h->e[2]))
			return RT_ERR_INVALID;
	}
	if (n > 0)
		memcpy(s->sides, sides, sizeof *sides * (size_t)n);
	s->nsides = n;
	return 0;
}

static void pre_free(rt_solver *s)
{
	free(s->minv);
	free(s->pre_scratch);
	free(s->pre_w);
	free(s->pre_dir);
	free(s->pre_f);
	s->minv = s->pre_scratch = s->pre_w = s->pre_dir = NULL;
	s->pre_f = NULL;
	s->pre_kind = PRE_NONE;
	s->pre_state = 0;
}

int rt_solver_precondition(rt_solver *s, int on, double mu, rt_err *err)
{
	pre_free(s);
	s->lambda = 0; /* the step's units change */
	if (!on)
		return 0;
	if (!isfinite(mu) || mu < 0)
		return rt_err_set(err, RT_ERR_INVALID, "preconditioner: mu = %g must be >= 0", mu);
	if (!(mu > 0) && !connected(s->n, s->w))
		return rt_err_set(err, RT_ERR_INVALID,
		                  "preconditioner is singular: the weighted pair graph is not "
		                  "connected");
	const int n = s->n, np = pad_n(n);
	const int kind = n <= RT_SOLVER_GN_MAX ? PRE_GN : PRE_LAP;
	const size_t mat = kind == PRE_GN ? (size_t)3 * n * (size_t)gn_ld(n) : (size_t)n * np;
	s->minv = aligned_alloc(64, (mat * sizeof(double) + 63) / 64 * 64);
	s->pre_scratch = malloc(pre_scratch_len(n, kind) * sizeof(double));
	s->pre_w = malloc((size_t)s->npairs * sizeof(double));
	s->pre_dir = kind == PRE_GN ? malloc(4 * (size_t)s->npairs * sizeof(double)) : NULL;
	/* the AVX-512 path's single-precision factor */
	const rt_solver_kernels *kf = kind == PRE_GN ? f32_kernels() : NULL;
	if (kf)
		s->pre_f = aligned_alloc(64, (kf->pre_f_bytes(n) + 63) / 64 * 64);
	const int f_missing = kf && !s->pre_f;
	if (!s->minv || !s->pre_scratch || !s->pre_w || (kind == PRE_GN && !s->pre_dir) ||
	    f_missing) {
		pre_free(s);
		return rt_err_set(err, RT_ERR_NOMEM, "out of memory for the preconditioner");
	}
	memset(s->minv, 0, mat * sizeof(double));
	if (kf) {
		memset(s->pre_f, 0, kf->pre_f_bytes(n));
		kf->pre_f_init(s->pre_f, n);
	}
	s->pre_kind = kind;
	s->mu_pre = mu;
	s->pre_state = 0;
	if (kind == PRE_LAP) { /* pose-free: build now, as it will be */
		pre_build(s, NULL);
		if (s->pre_state != 1) {
			pre_free(s);
			return rt_err_set(err, RT_ERR_INVALID,
			                  "preconditioner is singular: the weighted pair graph is "
			                  "not connected");
		}
	}
	return 0;
}

double rt_solver_pre_turn_default(int n)
{
	/* a rebuild costs O(n^3), an iteration O(n^2): the larger the body,
	 * the more turn it takes for a rebuild to pay (measured: 0.002 at 28
	 * points, 0.008 at 57; fewer points are not rebuilt more often) */
	const double t = RT_SOLVER_PRE_TURN * (n / 28.0) * (n / 28.0);
	return t < RT_SOLVER_PRE_TURN ? RT_SOLVER_PRE_TURN : t > 0.02 ? 0.02 : t;
}

void rt_solver_forget(rt_solver *s)
{
	s->lambda = 0;
	if (s->pre_kind == PRE_GN)
		s->pre_state = 0;
}

int rt_solver_init(rt_solver *s, int n, const double *w, rt_err *err)
{
	if (!s)
		return rt_err_set(err, RT_ERR_INVALID, "%s:%d: solver is NULL", __FILE__, __LINE__);
	memset(s, 0, sizeof *s);
	if (n < 2 || n > RT_SOLVER_MAX_N)
		return rt_err_set(err, RT_ERR_INVALID,
		                  "%s:%d: solver needs 2 <= n <= %d points, got %d", __FILE__,
		                  __LINE__, RT_SOLVER_MAX_N, n);
	if (!w)
		return rt_err_set(err, RT_ERR_INVALID, "%s:%d: solver weights are NULL", __FILE__,
		                  __LINE__);

	const int npairs = rt_npairs(n);
	for (int k = 0; k < npairs; k++)
		if (!isfinite(w[k]) || w[k] < 0)
			return rt_err_set(err, RT_ERR_INVALID,
			                  "%s:%d: solver weight %d is %g "
			                  "(must be finite and >= 0)",
			                  __FILE__, __LINE__, k, w[k]);

	double wscale;
	if (n > RT_SOLVER_DEG_MAX) {
		wscale = max_degree(n, w);
	} else {
		rt_wscan sc;
		rt_kernel_weights_scan_c(n, w, NULL, 0, &sc);
		wscale = sc.wscale;
	}

	const size_t bytes = RT_SOLVER_NBLOCKS * 3 * (size_t)pad_n(n) * sizeof(double);
	double *ws = aligned_alloc(64, bytes); /* a multiple of 64 */
	if (!ws)
		return rt_err_set(err, RT_ERR_NOMEM,
		                  "%s:%d: solver workspace (%zu bytes) for %d "
		                  "points",
		                  __FILE__, __LINE__, bytes, n);
	memset(ws, 0, bytes);

	s->n = n;
	s->npairs = npairs;
	s->w = w;
	s->ws = ws;
	s->lambda = 0; /* unset: the first solve takes the safe step */
	s->wscale = wscale;
	s->pre_turn = rt_solver_pre_turn_default(n);
	s->isa = rt_solver_isa_default();
	/* the single-precision tables, for the AVX-512 kernels */
	const rt_solver_kernels *kf = f32_kernels();
	if (kf) {
		s->f32 = aligned_alloc(64, (kf->f32_bytes(n) + 63) / 64 * 64);
		if (!s->f32) {
			free(ws);
			memset(s, 0, sizeof *s);
			return rt_err_set(err, RT_ERR_NOMEM, "%s:%d: solver tables for %d points",
			                  __FILE__, __LINE__, n);
		}
		memset(s->f32, 0, kf->f32_bytes(n));
		kf->f32_init(s->f32, n);
	}
	return 0;
}

void rt_solver_free(rt_solver *s)
{
	if (!s)
		return;
	free(s->ws);
	free(s->f32);
	s->ws = NULL;
	s->f32 = NULL;
	pre_free(s);
}

/* ------------------------------------------------------------ the plain method */

#define OBJ_FG(T_, H_)                                                                     \
	(K->eval_fg(n, np, w, d, (T_), (H_)) + (mu > 0 ? anchor_fg(n, np, mu, A, (T_), (H_)) : 0) + \
	 (s->nsides ? sides_fg(s, np, (T_), (H_)) : 0))
#define OBJ_F(T_)                                                                          \
	(K->eval_f(n, np, w, d, (T_)) + (mu > 0 ? anchor_fg(n, np, mu, A, (T_), NULL) : 0) + \
	 (s->nsides ? sides_fg(s, np, (T_), NULL) : 0))

RT_INLINE int solve_spg(rt_solver *s, const double *d, int max_iters, double gtol,
                        double dscale, int64_t deadline_ns, rt_solve_info *info)
{
	const int n = s->n, np = pad_n(n), nb = 3 * np;
	const rt_solver_kernels *K = kern(s);
	const double *w = s->w;
	/* Three position blocks with rotating roles (current iterate, best
	 * iterate, trial; the best may be the current one) and two gradient
	 * blocks (current, trial): no copies per iteration. */
	double *P[3] = {s->ws + BLK_P0 * nb, s->ws + BLK_P1 * nb, s->ws + BLK_P2 * nb};
	double *G = s->ws + BLK_G * nb, *H = s->ws + BLK_H * nb;
	int cur = 0, best_i = 0;

	const double iw = s->wscale > 0 ? 1 / s->wscale : 1;
	const double lmin = RT_SPG_LAMBDA_MIN * iw, lmax = RT_SPG_LAMBDA_MAX * iw;
	double lambda = s->lambda;
	if (!(lambda >= lmin && lambda <= lmax))
		lambda = 0.25 * iw; /* first call: the safe step */

	/* Stop test on the per-point norm, squared, of the gradient. A
	 * negative or NaN threshold never stops. */
	const double gthr = gtol * s->wscale * dscale;
	const int can_converge = gthr >= 0;
	const double gthr2 = gthr * gthr;

	const double mu = s->mu;
	const double *A = s->ws + BLK_A * nb;
	double f = OBJ_FG(P[cur], G);
	double best = f, C = f, Q = 1;
	double gg = dot_blocks(nb, G, G), gmax2 = max_point2(n, np, G);
	int iters = 0, evals = 1, converged = 0, deadline_hit = 0;

	for (;;) {
		if (can_converge && gmax2 <= gthr2) {
			converged = 1;
			break;
		}
		if (iters >= max_iters)
			break;
		if (deadline_ns && rt_now_ns() >= deadline_ns) {
			deadline_hit = 1;
			break;
		}
		const double gd = -lambda * gg; /* g^T d, d = -lambda g */
		if (!(gd < 0))
			break; /* zero gradient: nowhere to go */

		int tr = 0;
		while (tr == cur || tr == best_i)
			tr++;
		double *X = P[cur], *T = P[tr];

		/* Nonmonotone line search. The first trial (t = 1, usually
		 * accepted) gets its gradient in the same pass. */
		double t = 1, ft;
		int bt = 0, accepted = 0;
		for (;;) {
			axpy_blocks(nb, T, X, -t * lambda, G);
			ft = bt == 0 ? OBJ_FG(T, H) : OBJ_F(T);
			evals++;
			if (ft <= C + RT_SPG_DELTA * t * gd) {
				accepted = 1;
				break;
			}
			if (bt++ == RT_SPG_MAX_BACKTRACK)
				break;
			t = backtrack(t, f, ft, gd);
		}
		if (!accepted)
			break; /* no decrease at working precision */
		if (bt > 0) {
			ft = OBJ_FG(T, H);
			evals++;
		}
		iters++;

		/* Spectral step from s = step g, y = h - g:
		 * s^T s = step^2 g^T g, s^T y = step g^T (h - g). */
		const double step = -t * lambda;
		double gy = 0, hh = 0;
		{
			double acc1[RT_SOLVER_PAD] = {0}, acc2[RT_SOLVER_PAD] = {0};
			for (int i = 0; i < nb; i += RT_SOLVER_PAD)
				for (int j = 0; j < RT_SOLVER_PAD; j++) {
					acc1[j] += G[i + j] * (H[i + j] - G[i + j]);
					acc2[j] += H[i + j] * H[i + j];
				}
			gy = ((acc1[0] + acc1[1]) + (acc1[2] + acc1[3])) +
			     ((acc1[4] + acc1[5]) + (acc1[6] + acc1[7]));
			hh = ((acc2[0] + acc2[1]) + (acc2[2] + acc2[3])) +
			     ((acc2[4] + acc2[5]) + (acc2[6] + acc2[7]));
		}
		const double sts = step * step * gg, sty = step * gy;
		if (sty > 0 && isfinite(sts)) {
			lambda = sts / sty;
			if (!(lambda >= lmin))
				lambda = lmin;
			else if (lambda > lmax)
				lambda = lmax;
		} /* else: keep the previous spectral step */

		double Qn = RT_SPG_ETA * Q + 1;
		C = (RT_SPG_ETA * Q * C + ft) / Qn;
		Q = Qn;

		double *tmp = G;
		G = H;
		H = tmp;
		gg = hh;
		gmax2 = max_point2(n, np, G);
		cur = tr;
		f = ft;
		if (f < best) {
			best = f;
			best_i = cur;
		}
	}

	s->lambda = lambda;
	info->iterations = iters;
	info->evaluations = evals;
	info->stress = best;
	info->converged = converged;
	info->deadline_hit = deadline_hit;
	return best_i;
}

/* ------------------------------------------------------------ the preconditioned method */

/* The single-precision phase (AVX-512) ends once a step can only gain less
 * than RT_F32_SWITCH of the objective (-g^T d; single precision resolves
 * about 1e-7 of it), once the positional test max |P^-1 g| has come down
 * to RT_F32_POS of the largest distance (single-precision gradients have
 * a noise floor a few decades below), or when its line search fails; the
 * rest of the solve is in double precision. */
#define RT_F32_SWITCH 1e-5
#define RT_F32_POS    1e-5

RT_INLINE int solve_qn(rt_solver *s, const double *d, int max_iters, double gtol, double dscale,
                       int64_t deadline_ns, rt_solve_info *info, int use_f32)
{
	const int n = s->n, np = pad_n(n), nb = 3 * np;
	const rt_solver_kernels *K = kern(s);
	const double *w = s->w;
	double *X = s->ws + BLK_P0 * nb, *T = s->ws + BLK_P1 * nb;
	double *G = s->ws + BLK_G * nb, *H = s->ws + BLK_H * nb;
	double *ZG = s->ws + BLK_ZG * nb, *ZH = s->ws + BLK_ZH * nb;
	double *Qv = s->ws + BLK_Q * nb, *D = s->ws + BLK_D * nb;
	double *Sm[RT_SOLVER_LBFGS_M], *Ym[RT_SOLVER_LBFGS_M], *Zm[RT_SOLVER_LBFGS_M];
	double rho[RT_SOLVER_LBFGS_M] = {0}, alpha[RT_SOLVER_LBFGS_M] = {0};
	for (int i = 0; i < RT_SOLVER_LBFGS_M; i++) {
		Sm[i] = s->ws + (BLK_MEM + 3 * i) * nb;
		Ym[i] = Sm[i] + nb;
		Zm[i] = Ym[i] + nb;
	}
	int head = 0, cnt = 0, rebuilds = 0;
	double sg = 0; /* s_newest^T g */

	/* P: built at this start when it is missing, when the weights asked
	 * for it, or when the pairs have turned since it was built */
	const int gn = s->pre_kind == PRE_GN;
	/* (the single-precision phase takes the turn test in its first
	 * evaluation, below) */
	if (s->pre_state != 1 ||
	    (gn && !use_f32 && (s->pre_turn <= 0 || !(K->pre_turned(s, X) < s->pre_turn)))) {
		pre_build(s, X);
		rebuilds++;
	}
	int next_check = RT_PRE_CHECK_FIRST;

	const double lmin = RT_SPG_LAMBDA_MIN, lmax = RT_SPG_LAMBDA_MAX;
	/* the first step: the Gauss-Newton step (P is half the Hessian);
	 * starting from the last solve's gamma instead was measured to need
	 * more iterations */
	double gamma = 0.5;
	const double gthr = gtol * dscale;
	const int can_converge = gthr >= 0;
	const double gthr2 = gthr * gthr;
	/* unpreconditioned fallback (pre_state 2): P = 4 wscale I */
	const double ident = s->wscale > 0 ? 0.25 / s->wscale : 1;
#define APPLY(G_, Z_)                                                                      \
	do {                                                                                \
		if (s->pre_state == 1)                                                      \
			K->pre_apply(s, (G_), (Z_));                                        \
		else                                                                        \
			for (int i_ = 0; i_ < nb; i_++)                                     \
				(Z_)[i_] = ident * (G_)[i_];                                \
	} while (0)

	const double mu = s->mu;
	const double *A = s->ws + BLK_A * nb;
	/* the single-precision phase (AVX-512): from the start until it stops
	 * resolving the progress */
	int lowp = use_f32 && K->f32_fg != NULL;
	if (lowp)
		K->f32_start(s, d, X);
#define QN_FG(T_, H_)                                                              \
	((lowp ? K->f32_fg(s, (T_), (H_)) : K->eval_fg(n, np, w, d, (T_), (H_))) + \
	 (mu > 0 ? anchor_fg(n, np, mu, A, (T_), (H_)) : 0) +                      \
	 (s->nsides ? sides_fg(s, np, (T_), (H_)) : 0))
#define QN_F(T_)                                                                 \
	((lowp ? K->f32_f(s, (T_)) : K->eval_f(n, np, w, d, (T_))) +            \
	 (mu > 0 ? anchor_fg(n, np, mu, A, (T_), NULL) : 0) +                    \
	 (s->nsides ? sides_fg(s, np, (T_), NULL) : 0))
#define QN_EQ5(T_) (lowp ? K->f32_f(s, (T_)) : K->eval_f(n, np, w, d, (T_)))
	double f;
	if (lowp && gn && !rebuilds) {
		double turned;
		f = K->f32_fg_turn(s, X, G, &turned) + (mu > 0 ? anchor_fg(n, np, mu, A, X, G) : 0) +
		    (s->nsides ? sides_fg(s, np, X, G) : 0);
		if (s->pre_turn <= 0 || !(turned < s->pre_turn)) {
			pre_build(s, X);
			rebuilds++;
		}
	} else {
		f = QN_FG(X, G);
	}
	APPLY(G, ZG);
	double gmax2 = max_point2(n, np, ZG);
	int iters = 0, evals = 1, converged = 0, deadline_hit = 0;
	const double f32_pos2 = RT_F32_POS * dscale * RT_F32_POS * dscale;
	/* out of the single-precision phase: the objective and gradient at X
	 * again, in double precision */
#define TO_DOUBLE()                                                             \
	do {                                                                    \
		lowp = 0;                                                       \
		f = QN_FG(X, G);                                                \
		evals++;                                                        \
		APPLY(G, ZG);                                                   \
		gmax2 = max_point2(n, np, ZG);                                  \
	} while (0)

	for (;;) {
		if (can_converge && gmax2 <= gthr2) {
			converged = 1;
			break;
		}
		if (iters >= max_iters)
			break;
		if (deadline_ns && rt_now_ns() >= deadline_ns) {
			deadline_hit = 1;
			break;
		}
		/* D = H g (the step is -D), H the L-BFGS inverse with H0 =
		 * gamma P^-1 */
		double gd = -qn_direction(nb, cnt, head, gamma, sg, G, ZG, Qv, D, Sm, Ym, Zm, rho,
		                          alpha);
		if (!(gd < 0) && cnt > 0) { /* not a descent direction (rounding): restart */
			cnt = 0;
			gd = -qn_direction(nb, 0, head, gamma, sg, G, ZG, Qv, D, Sm, Ym, Zm, rho, alpha);
		}
		if (lowp && (!(-gd > RT_F32_SWITCH * fabs(f)) || gmax2 <= f32_pos2)) {
			TO_DOUBLE();
			continue;
		}
		if (!(gd < 0))
			break; /* zero gradient: nowhere to go */

		/* Armijo search from the full step; the first trial gets its
		 * gradient in the same pass */
		double t = 1, fnew;
		int bt = 0, accepted = 0;
		for (;;) {
			axpy_blocks(nb, T, X, -t, D);
			fnew = bt == 0 ? QN_FG(T, H) : QN_F(T);
			evals++;
			if (fnew <= f + RT_SPG_DELTA * t * gd) {
				accepted = 1;
				break;
			}
			if (bt++ == RT_SPG_MAX_BACKTRACK)
				break;
			t = backtrack(t, f, fnew, gd);
		}
		if (!accepted) {
			if (lowp) {
				TO_DOUBLE();
				continue;
			}
			break; /* no decrease at working precision */
		}
		if (bt > 0) {
			fnew = QN_FG(T, H);
			evals++;
		}
		iters++;
		APPLY(H, ZH);

		/* the pair s = T - X = -t D, y = h - g, P^-1 y = zh - zg */
		double sy, yzy, sh;
		qn_pair(nb, T, X, H, G, ZH, ZG, Sm[head], Ym[head], Zm[head], &sy, &yzy, &sh);
		if (sy > 0 && yzy > 0 && isfinite(sy) && isfinite(yzy)) {
			sg = sh;
			rho[head] = 1 / sy;
			head = (head + 1) % RT_SOLVER_LBFGS_M;
			cnt += cnt < RT_SOLVER_LBFGS_M;
			const double gm = sy / yzy;
			gamma = gm < lmin ? lmin : gm > lmax ? lmax : gm;
		} else if (cnt > 0) {
			/* the pair is dropped (no curvature along s); its slot
			 * held the oldest pair when the memory was full */
			cnt -= cnt == RT_SOLVER_LBFGS_M;
			sg = cnt > 0 ? dot_blocks(nb, Sm[QN_RING(0)], H) : 0;
		}

		double *tmp = X;
		X = T;
		T = tmp;
		tmp = G;
		G = H;
		H = tmp;
		tmp = ZG;
		ZG = ZH;
		ZH = tmp;
		f = fnew;
		gmax2 = max_point2(n, np, ZG);

		/* long solves: rebuild P once the iterate has turned away */
		if (gn && iters == next_check) {
			next_check *= 2;
			if (s->pre_state == 1 && !(K->pre_turned(s, X) < RT_PRE_TURN_MID * s->pre_turn)) {
				pre_build(s, X);
				rebuilds++;
				APPLY(G, ZG);
				gmax2 = max_point2(n, np, ZG);
				cnt = 0;
			}
		}
	}
#undef APPLY
	s->lambda = gamma;
	info->iterations = iters;
	info->evaluations = evals;
	/* eq. 5 alone (without the anchor term), in the precision the solve
	 * ended in */
	info->stress = mu > 0 || s->nsides ? QN_EQ5(X) : f;
#undef QN_FG
#undef QN_F
#undef QN_EQ5
#undef TO_DOUBLE
	info->converged = converged;
	info->deadline_hit = deadline_hit;
	info->rebuilds = rebuilds;
	return X == s->ws + BLK_P0 * nb ? 0 : 1;
}

#undef OBJ_FG
#undef OBJ_F

/* Each method compiled once per instruction set, so its vector algebra
 * uses the widest vectors (its kernels come from s's dispatch table). */
static int solve_spg_scalar(rt_solver *s, const double *d, int it, double gtol, double ds,
                            int64_t dl, rt_solve_info *info)
{
	return solve_spg(s, d, it, gtol, ds, dl, info);
}
static int solve_qn_scalar(rt_solver *s, const double *d, int it, double gtol, double ds,
                           int64_t dl, rt_solve_info *info)
{
	return solve_qn(s, d, it, gtol, ds, dl, info, 0);
}
#if RT_SOLVER_X86
RT_AVX2_FN static int solve_spg_avx2(rt_solver *s, const double *d, int it, double gtol,
                                     double ds, int64_t dl, rt_solve_info *info)
{
	return solve_spg(s, d, it, gtol, ds, dl, info);
}
RT_AVX2_FN static int solve_qn_avx2(rt_solver *s, const double *d, int it, double gtol,
                                    double ds, int64_t dl, rt_solve_info *info)
{
	return solve_qn(s, d, it, gtol, ds, dl, info, 0);
}
RT_AVX512_FN static int solve_spg_avx512(rt_solver *s, const double *d, int it, double gtol,
                                         double ds, int64_t dl, rt_solve_info *info)
{
	return solve_spg(s, d, it, gtol, ds, dl, info);
}
RT_AVX512_FN static int solve_qn_avx512(rt_solver *s, const double *d, int it, double gtol,
                                        double ds, int64_t dl, rt_solve_info *info)
{
	return solve_qn(s, d, it, gtol, ds, dl, info, s->f32 != NULL);
}
#endif

int rt_solver_solve(rt_solver *s, const double *d, double (*x)[3], int max_iters, double gtol,
                    int64_t deadline_ns, rt_solve_info *info)
{
	rt_solve_info dummy;
	if (!info)
		info = &dummy;
	memset(info, 0, sizeof *info);
	if (!s || !s->ws || !d || !x)
		return RT_ERR_INVALID;

	const int n = s->n, np = pad_n(n), nb = 3 * np;

	/* Validate before touching anything. */
	double dscale = 0;
	const rt_solver_kernels *K = kern(s);
	if (K->scan_d(s->npairs, d, &dscale))
		return RT_ERR_INVALID;
	for (int u = 0; u < n; u++)
		for (int i = 0; i < 3; i++)
			if (!isfinite(x[u][i]))
				return RT_ERR_INVALID;

	double *P0 = s->ws + BLK_P0 * nb;
	for (int u = 0; u < n; u++) {
		P0[u] = x[u][0];
		P0[np + u] = x[u][1];
		P0[2 * np + u] = x[u][2];
	}
	const int qn = s->minv != NULL;
	int best;
	switch (s->isa) {
#if RT_SOLVER_X86
	case RT_ISA_AVX512:
		best = qn ? solve_qn_avx512(s, d, max_iters, gtol, dscale, deadline_ns, info)
		          : solve_spg_avx512(s, d, max_iters, gtol, dscale, deadline_ns, info);
		break;
	case RT_ISA_AVX2:
		best = qn ? solve_qn_avx2(s, d, max_iters, gtol, dscale, deadline_ns, info)
		          : solve_spg_avx2(s, d, max_iters, gtol, dscale, deadline_ns, info);
		break;
#endif
	default:
		best = qn ? solve_qn_scalar(s, d, max_iters, gtol, dscale, deadline_ns, info)
		          : solve_spg_scalar(s, d, max_iters, gtol, dscale, deadline_ns, info);
		break;
	}
	const double *B = s->ws + (BLK_P0 + best) * nb;
	for (int u = 0; u < n; u++) {
		x[u][0] = B[u];
		x[u][1] = B[np + u];
		x[u][2] = B[2 * np + u];
	}
	/* eq. 5 alone, without the anchor term */
	if ((s->mu > 0 || s->nsides) && !qn)
		info->stress = K->eval_f(n, np, s->w, d, B);
	return 0;
}
