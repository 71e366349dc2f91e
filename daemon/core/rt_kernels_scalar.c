/* retargetd core: the solver's portable kernels (rt_solver_kernels.h), in
 * double precision, for any CPU: the stress + gradient pass and the
 * stress-only pass of line-search trials over upper-triangle rows, the
 * preconditioner (rt_kernels_portable.h), the weight and distance scans. */
#include <math.h>
#include <string.h>

#include "rt_kernels_portable.h"
#include "rt_solver.h"
#include "rt_solver_kernels.h"

/* Stress and gradient at the SoA point p (x, y, z blocks of np doubles),
 * gradient into g (same layout). One pass over the rows u; the inner loop
 * over v > u is contiguous in w, d, p and g. */
static double eval_fg_scalar(int n, int np, const double *restrict w, const double *restrict d,
                             const double *restrict p, double *restrict g)
{
	const double *px = p, *py = p + np, *pz = p + 2 * np;
	double *gx = g, *gy = g + np, *gz = g + 2 * np;
	double f = 0;

	memset(g, 0, 3 * (size_t)np * sizeof *g);
	for (int u = 0; u < n - 1; u++) {
		const int m = n - u - 1;
		const double xu = px[u], yu = py[u], zu = pz[u];
		const double *restrict xv = px + u + 1;
		const double *restrict yv = py + u + 1;
		const double *restrict zv = pz + u + 1;
		double *restrict gxv = gx + u + 1;
		double *restrict gyv = gy + u + 1;
		double *restrict gzv = gz + u + 1;
		double fu = 0, gxu = 0, gyu = 0, gzu = 0;

		for (int k = 0; k < m; k++) {
			double ex = xu - xv[k], ey = yu - yv[k], ez = zu - zv[k];
			double r = sqrt(ex * ex + ey * ey + ez * ez);
			double we = w[k] * (r - d[k]);
			fu += we * (r - d[k]);
			/* zero distance: no gradient (a subgradient) */
			double c = r > 0 ? 2 * we / r : 0;
			gxu += c * ex;
			gyu += c * ey;
			gzu += c * ez;
			gxv[k] -= c * ex;
			gyv[k] -= c * ey;
			gzv[k] -= c * ez;
		}
		gx[u] += gxu;
		gy[u] += gyu;
		gz[u] += gzu;
		f += fu;
		w += m;
		d += m;
	}
	return f;
}

/* Stress only, for line-search trials. */
static double eval_f_scalar(int n, int np, const double *restrict w, const double *restrict d,
                            const double *restrict p)
{
	const double *px = p, *py = p + np, *pz = p + 2 * np;
	double f = 0;

	for (int u = 0; u < n - 1; u++) {
		const int m = n - u - 1;
		const double xu = px[u], yu = py[u], zu = pz[u];
		const double *xv = px + u + 1, *yv = py + u + 1, *zv = pz + u + 1;
		double fu = 0;

		for (int k = 0; k < m; k++) {
			double ex = xu - xv[k], ey = yu - yv[k], ez = zu - zv[k];
			double r = sqrt(ex * ex + ey * ey + ez * ez);
			fu += w[k] * (r - d[k]) * (r - d[k]);
		}
		f += fu;
		w += m;
		d += m;
	}
	return f;
}

static int pre_build_scalar(rt_solver *s, const double *p, double iso)
{
	return pre_build_body(s, p, iso);
}
static void pre_apply_scalar(const rt_solver *s, const double *g, double *z)
{
	pre_apply_body(s, g, z);
}
static double gn_turn_scalar(const rt_solver *s, const double *p)
{
	return gn_turn(s->n, pad_n(s->n), s->w, p, s->pre_dir);
}

/* In eight-lane vectors with a fixed order, so that every instruction set
 * (and rt_solver_init) gets the same wscale, to the bit. */
RT_INLINE void weights_scan_body(int n, const double *restrict w, const double *restrict pw,
                                 double tol, rt_wscan *o)
{
	double deg[RT_SOLVER_DEG_MAX + 8], dd[RT_SOLVER_DEG_MAX + 8], db[RT_SOLVER_DEG_MAX + 8];
	for (int u = 0; u < n + 8; u++)
		deg[u] = dd[u] = db[u] = 0;
	const v8d zero = {0}, big = zero + 1.7976931348623157e308;
	const v8l lane = {0, 1, 2, 3, 4, 5, 6, 7}, absm = (v8l){0} + 0x7fffffffffffffffLL;
	v8l bad = {0}, zr = {0};
	for (int u = 0, k = 0; u < n - 1; u++) {
		const int len = n - u - 1;
		v8d sum = zero, sd = zero, sb = zero;
		for (int j = 0; j < len; j += 8) {
			v8d x = zero, p = zero;
			if (len - j >= 8) {
				x = ld8(w + k + j);
				if (pw)
					p = ld8(pw + k + j);
			} else {
				for (int l = 0; l < len - j; l++) {
					x[l] = w[k + j + l];
					if (pw)
						p[l] = pw[k + j + l];
				}
			}
			const v8l valid = lane < (v8l){0} + (len - j);
			bad |= (~(x >= zero) | (x > big)) & valid; /* NaN, < 0, +inf */
			zr |= (x == zero) & valid;
			sum += x;
			st8(deg + u + 1 + j, ld8(deg + u + 1 + j) + x);
			if (pw) {
				const v8d c = (v8d)((v8l)(x - p) & absm);
				sd += c;
				sb += p;
				st8(dd + u + 1 + j, ld8(dd + u + 1 + j) + c);
				st8(db + u + 1 + j, ld8(db + u + 1 + j) + p);
			}
		}
		deg[u] += hsum8(sum);
		if (pw) {
			dd[u] += hsum8(sd);
			db[u] += hsum8(sb);
		}
		k += len;
	}
	double m = 0;
	int moved = 0, anybad = 0, anyzero = 0;
	for (int l = 0; l < 8; l++) {
		anybad |= bad[l] != 0;
		anyzero |= zr[l] != 0;
	}
	for (int u = 0; u < n; u++) {
		m = deg[u] > m ? deg[u] : m;
		moved |= pw && !(dd[u] <= tol * db[u]);
	}
	o->bad = anybad;
	o->zero = anyzero;
	o->moved = moved;
	o->wscale = m;
}

void rt_kernel_weights_scan_c(int n, const double *w, const double *pw, double tol, rt_wscan *o)
{
	weights_scan_body(n, w, pw, tol, o);
}

/* Are the distances finite? Their largest (0 if none is positive) into
 * *dmax. Returns 0 or -1. */
int rt_kernel_scan_d_c(int npairs, const double *d, double *dmax)
{
	double m = 0;
	for (int k = 0; k < npairs; k++) {
		if (!isfinite(d[k]))
			return -1;
		m = d[k] > m ? d[k] : m;
	}
	*dmax = m;
	return 0;
}

static int cpu_has_scalar(void)
{
	return 1;
}

const rt_solver_kernels rt_kernels_scalar = {
	.isa = RT_ISA_SCALAR,
	.cpu_has = cpu_has_scalar,
	.eval_fg = eval_fg_scalar,
	.eval_f = eval_f_scalar,
	.pre_build = pre_build_scalar,
	.pre_apply = pre_apply_scalar,
	.pre_turned = gn_turn_scalar,
	.weights_scan = rt_kernel_weights_scan_c,
	.scan_d = rt_kernel_scan_d_c,
};
