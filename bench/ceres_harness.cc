// retarget-bench: the Ceres Solver peers (see ceres_harness.h).
//
// Both peers minimise exactly eq. 5 with analytic derivatives:
//  - Levenberg-Marquardt: one residual block per pair u < v,
//    r = sqrt(w_uv) (|x_u - x_v| - d_uv), on the two 3-vector parameter
//    blocks x_u and x_v (Ceres's cost is sum r^2 / 2 = stress / 2, the same
//    minimiser);
//  - GradientProblemSolver with L-BFGS on the flat 3n vector, cost = stress.
// The Problem (or GradientProblem) is built once per run and reused for
// every frame: that is the cheapest way to use Ceres on a stream of
// problems with a fixed structure, so per-frame times are Ceres's own
// preprocessing and minimisation, not our problem construction.
#include "ceres_harness.h"

#include <cmath>
#include <cstdio>
#include <cstring>
#include <memory>
#include <new>
#include <string>
#include <vector>

#include <ceres/ceres.h>

extern "C" {
#include "rt_solver.h"
}

namespace {

// The frame being solved: set before each Solve, read by the cost
// functions.
struct Frame {
	const double *w = nullptr;
	const double *d = nullptr;
};

class PairCost final : public ceres::SizedCostFunction<1, 3, 3> {
public:
	PairCost(const Frame *frame, int k) : frame_(frame), k_(k) {}

	bool Evaluate(double const *const *p, double *residual, double **jac) const override
	{
		const double *a = p[0], *b = p[1];
		const double e[3] = {a[0] - b[0], a[1] - b[1], a[2] - b[2]};
		const double r = std::sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2]);
		const double sw = std::sqrt(frame_->w[k_]);
		residual[0] = sw * (r - frame_->d[k_]);
		if (jac) {
			// zero distance: a zero (sub)gradient, as rt_stress
			const double c = r > 0 ? sw / r : 0;
			for (int i = 0; i < 3; i++) {
				if (jac[0])
					jac[0][i] = c * e[i];
				if (jac[1])
					jac[1][i] = -c * e[i];
			}
		}
		return true;
	}

private:
	const Frame *frame_;
	int k_;
};

class Stress final : public ceres::FirstOrderFunction {
public:
	Stress(const Frame *frame, int n) : frame_(frame), n_(n) {}

	// The library's own eq. 5 with its gradient (the same evaluator the
	// liblbfgs peer uses).
	bool Evaluate(const double *x, double *cost, double *g) const override
	{
		*cost = rt_stress(n_, frame_->w, frame_->d, reinterpret_cast<const double(*)[3]>(x),
				  reinterpret_cast<double(*)[3]>(g));
		return true;
	}
	int NumParameters() const override { return 3 * n_; }

private:
	const Frame *frame_;
	int n_;
};

ceres::LinearSolverType lm_linear_solver()
{
	// Every pair couples two points, so J^T J is dense, yet Ceres's
	// block-sparse normal equations + CHOLMOD beat DENSE_NORMAL_CHOLESKY
	// (which forms J^T J from a dense J), DENSE_QR and CGNR on these
	// problems: measured 1.1 ms against 2.1 (dense Cholesky), 3.8 (QR) per
	// frame at 28 points, 32 ms against 540 and 1500 at 161. The fastest
	// available is the fair peer.
	if (ceres::IsSparseLinearAlgebraLibraryTypeAvailable(ceres::SUITE_SPARSE))
		return ceres::SPARSE_NORMAL_CHOLESKY;
	return ceres::DENSE_NORMAL_CHOLESKY;
}

} // namespace

struct bench_ceres {
	bench_ceres_kind kind;
	int n;
	Frame frame;
	std::vector<double> x; // n x 3, the parameter blocks / vector
	std::unique_ptr<ceres::Problem> problem;
	std::unique_ptr<ceres::GradientProblem> gproblem;
	ceres::Solver::Options lm;
	ceres::GradientProblemSolver::Options gd;
};

extern "C" bench_ceres *bench_ceres_new(bench_ceres_kind kind, int n)
{
	try {
		auto c = std::make_unique<bench_ceres>();
		c->kind = kind;
		c->n = n;
		c->x.assign(3 * static_cast<size_t>(n), 0.0);
		if (kind == BENCH_CERES_LM) {
			c->problem = std::make_unique<ceres::Problem>();
			for (int u = 0, k = 0; u < n; u++)
				for (int v = u + 1; v < n; v++, k++)
					c->problem->AddResidualBlock(new PairCost(&c->frame, k), nullptr,
								     &c->x[3 * u], &c->x[3 * v]);
			ceres::Solver::Options &o = c->lm;
			o.minimizer_type = ceres::TRUST_REGION;
			o.trust_region_strategy_type = ceres::LEVENBERG_MARQUARDT;
			o.linear_solver_type = lm_linear_solver();
			o.num_threads = 1;
			o.logging_type = ceres::SILENT;
			o.minimizer_progress_to_stdout = false;
			o.function_tolerance = 0;
			o.gradient_tolerance = 0;
			o.parameter_tolerance = 0;
			std::string why;
			if (!o.IsValid(&why)) {
				std::fprintf(stderr, "retarget-bench: Ceres LM options: %s\n", why.c_str());
				return nullptr;
			}
		} else {
			c->gproblem = std::make_unique<ceres::GradientProblem>(new Stress(&c->frame, n));
			ceres::GradientProblemSolver::Options &o = c->gd;
			o.line_search_direction_type = ceres::LBFGS;
			o.logging_type = ceres::SILENT;
			o.minimizer_progress_to_stdout = false;
			o.function_tolerance = 0;
			o.gradient_tolerance = 0;
			o.parameter_tolerance = 0;
			std::string why;
			if (!o.IsValid(&why)) {
				std::fprintf(stderr, "retarget-bench: Ceres L-BFGS options: %s\n",
					     why.c_str());
				return nullptr;
			}
		}
		return c.release();
	} catch (const std::exception &e) {
		std::fprintf(stderr, "retarget-bench: Ceres setup: %s\n", e.what());
		return nullptr;
	}
}

extern "C" void bench_ceres_free(bench_ceres *c)
{
	delete c;
}

extern "C" int bench_ceres_solve(bench_ceres *c, const double *w, const double *d, double *x,
				 int max_iters, int *iterations, int *evaluations)
{
	try {
		c->frame.w = w;
		c->frame.d = d;
		const size_t m = 3 * static_cast<size_t>(c->n);
		std::memcpy(c->x.data(), x, m * sizeof(double));
		int it = 0, ev = 0;
		if (c->kind == BENCH_CERES_LM) {
			c->lm.max_num_iterations = max_iters;
			ceres::Solver::Summary s;
			ceres::Solve(c->lm, c->problem.get(), &s);
			if (s.termination_type == ceres::FAILURE)
				return -1;
			it = static_cast<int>(s.iterations.size()) - 1;
			ev = s.num_residual_evaluations + s.num_jacobian_evaluations;
		} else {
			c->gd.max_num_iterations = max_iters;
			ceres::GradientProblemSolver::Summary s;
			ceres::Solve(c->gd, *c->gproblem, c->x.data(), &s);
			if (s.termination_type == ceres::FAILURE)
				return -1;
			it = static_cast<int>(s.iterations.size()) - 1;
			ev = s.num_cost_evaluations + s.num_gradient_evaluations;
		}
		std::memcpy(x, c->x.data(), m * sizeof(double));
		if (iterations)
			*iterations = it;
		if (evaluations)
			*evaluations = ev;
		return 0;
	} catch (const std::exception &e) {
		std::fprintf(stderr, "retarget-bench: Ceres: %s\n", e.what());
		return -1;
	}
}

extern "C" const char *bench_ceres_describe(bench_ceres_kind kind)
{
	static char buf[2][160];
	char *b = buf[kind == BENCH_CERES_LM ? 0 : 1];
	if (kind == BENCH_CERES_LM)
		std::snprintf(b, sizeof buf[0],
			      "Ceres %s Levenberg-Marquardt, %s, one residual block per pair",
			      CERES_VERSION_STRING,
			      ceres::LinearSolverTypeToString(lm_linear_solver()));
	else
		std::snprintf(b, sizeof buf[1], "Ceres %s GradientProblemSolver, L-BFGS (rank 20)",
			      CERES_VERSION_STRING);
	return b;
}
