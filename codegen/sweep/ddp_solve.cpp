// The whole DDP solve in one C call: a line-by-line port of ddp_runtime/ddp.py (DDPSolver.solve with
// its pieces initial_rollout, derivatives, terminal, backward_pass, line_search, small_feedforward,
// converged, final_gains and Tassa's regularization schedule) and of ddp_runtime/forward.py (Rollout).
//
// One translation unit with the backward sweep (this file includes backward_sweep.cpp, whose box QP
// and sweep it calls unchanged), built per model size by codegen/sweep_build.py. The generated model
// functions are called per knot through their function pointers (ddp_fn): no horizon-specific code,
// so any N costs the same per knot. All buffers belong to the handle (ddp_solver_create) and are
// resized only when N changes; one caller at a time per handle (the caller's ddp_fn work arrays too).
// The caller (ddp_runtime/compiled.py) binds the generated functions' ports by name and passes them
// in the order documented in ddp_sweep.h; it releases the GIL around the call (cffi does).
//
// Layouts: the caller's arrays are C-contiguous (row-major), knot first, as the numpy arrays of
// ddp.py; CasADi's outputs are column-major per knot and are transposed where ddp.py transposes
// (DDPSolver.derivatives / model.blocks; forward.Rollout passes K transposed per knot).
// What ddp.py computes with numpy sums (the line search's costs, the stopping rules) is computed here
// in the same order of operations where it matters for bit equality (sequential sums over knots).

#include "backward_sweep.cpp"

#include <chrono>
#include <vector>

namespace {

using Clock = std::chrono::steady_clock;

double seconds_since(Clock::time_point t0) {
    return std::chrono::duration<double>(Clock::now() - t0).count();
}

struct Traj {
    std::vector<double> X, U, V;  // (N+1, nx), (N, nu), (N, nu) (V: squash mode)
    double J = 0.0;
    bool finite = false;

    void resize(int N, int nu) {
        X.assign(size_t(N + 1) * NX, 0.0);
        U.assign(size_t(N) * nu, 0.0);
        V.assign(size_t(N) * nu, 0.0);
    }
    const double* controls(bool squash) const { return squash ? V.data() : U.data(); }
};

struct Solver {
    Sweep sweep;
    int N = -1;
    // derivatives at the nominal, row-major per knot (HorizonDerivatives)
    std::vector<double> Fx, Fu, lx, lu, lxx, luu, lux;
    double lf_x[NX], lf_xx[NX * NX];
    // gains: g holds those of the last successful sweep, t is the sweep's scratch (swapped on success)
    std::vector<double> gk, gK, tk, tK;
    std::vector<double> Qu, Quu, Qux;  // the sweep's diagnostics (not returned)
    std::vector<double> zeros_k, zeros_K, zeros_X;
    Traj cur, trial;
    // per-knot scratch for the generated calls
    double knot_out[NX + NX * NX + NX * NU_BUILT + 1 + NX + NU_BUILT + NX * NX + NU_BUILT * NU_BUILT +
                    NU_BUILT * NX];
    double K_cm[NU_BUILT * NX];
    double fwd_x[NX], fwd_v[NU_BUILT], fwd_u[NU_BUILT], fwd_l;
    double term_l, term_x[NX], term_xx[NX * NX];
    double alpha_buf;

    Solver(int nu, double eps, int iters) : sweep(nu, eps, iters) {}

    void resize(int n) {
        if (n == N) return;
        N = n;
        const size_t Ns = size_t(n), nu = NU_BUILT;
        Fx.assign(Ns * NX * NX, 0.0);
        Fu.assign(Ns * NX * nu, 0.0);
        lx.assign(Ns * NX, 0.0);
        lu.assign(Ns * nu, 0.0);
        lxx.assign(Ns * NX * NX, 0.0);
        luu.assign(Ns * nu * nu, 0.0);
        lux.assign(Ns * nu * NX, 0.0);
        gk.assign(Ns * nu, 0.0);
        gK.assign(Ns * nu * NX, 0.0);
        tk.assign(Ns * nu, 0.0);
        tK.assign(Ns * nu * NX, 0.0);
        Qu.assign(Ns * nu, 0.0);
        Quu.assign(Ns * nu * nu, 0.0);
        Qux.assign(Ns * nu * NX, 0.0);
        zeros_k.assign(Ns * nu, 0.0);
        zeros_K.assign(Ns * nu * NX, 0.0);
        zeros_X.assign((Ns + 1) * NX, 0.0);
        cur.resize(n, NU_BUILT);
        trial.resize(n, NU_BUILT);
    }
};

void solve_message(ddp_solve_args* s, const char* fmt, ...) __attribute__((format(printf, 2, 3)));
void solve_message(ddp_solve_args* s, const char* fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    std::vsnprintf(s->message, sizeof(s->message), fmt, ap);
    va_end(ap);
}

inline int call(const ddp_fn& f) { return f.fn(f.arg, f.res, f.iw, f.w, 0); }

// The generated terminal cost at x_N (with the state-bound term: the bounds, knot N's multipliers,
// the penalty): its value, gradient (nx) and Hessian (nx * nx, column-major as CasADi writes it).
int terminal(ddp_solve_args* s, const double* xN, double* l, double* l_x, double* l_xx) {
    const ddp_fn& t = s->term;
    t.arg[0] = xN;
    t.arg[1] = s->x_ref;
    t.arg[2] = s->P_N;
    t.arg[3] = s->x_min;
    t.arg[4] = s->x_max;
    t.arg[5] = s->mult_lo + size_t(s->N) * NX;
    t.arg[6] = s->mult_hi + size_t(s->N) * NX;
    t.arg[7] = &s->rho;
    t.arg[8] = s->mult_h;
    t.arg[9] = s->h_on;
    t.arg[10] = s->p;
    t.res[0] = l;
    t.res[1] = l_x;
    t.res[2] = l_xx;
    int st = call(t);
    if (st != 0) {
        solve_message(s, "generated terminal returned status %d", st);
        return DDP_FAIL_INTERNAL;
    }
    return DDP_OK;
}

bool all_finite(const double* a, size_t n) {
    for (size_t j = 0; j < n; ++j)
        if (!std::isfinite(a[j])) return false;
    return true;
}

// forward.Rollout.__call__: u = NC(ubar + alpha k + K (x - xbar)); J = sum l + l_f (eq. 2.2)
int rollout(Solver& S, ddp_solve_args* s, const double* x0, const double* Xbar, const double* Ubar,
            const double* k, const double* K, double alpha, Traj& out) {
    const int N = s->N, nu = NU_BUILT;
    const bool squash = s->mode == DDP_MODE_SQUASH;
    const ddp_fn& f = s->fwd;
    S.alpha_buf = alpha;
    std::memcpy(out.X.data(), x0, sizeof(double) * NX);
    double J = 0.0;
    f.arg[5] = &S.alpha_buf;
    f.arg[6] = s->p;
    f.arg[7] = &s->dt;
    f.arg[8] = s->x_ref;
    f.arg[10] = s->R;
    f.arg[11] = s->u_ref;
    f.arg[12] = s->x_min;
    f.arg[13] = s->x_max;
    f.arg[16] = &s->rho;
    f.arg[17] = s->roll_min;
    f.arg[18] = s->roll_max;
    f.arg[20] = s->g_on;
    f.arg[4] = S.K_cm;
    f.res[0] = S.fwd_x;
    if (squash) {
        f.res[1] = S.fwd_v;
        f.res[2] = S.fwd_u;
        f.res[3] = &S.fwd_l;
    } else {
        f.res[1] = S.fwd_u;
        f.res[2] = &S.fwd_l;
    }
    for (int i = 0; i < N; ++i) {
        const double* Ki = K + size_t(i) * nu * NX;  // row-major (nu, nx) -> column-major for CasADi
        for (int r = 0; r < nu; ++r)
            for (int c = 0; c < NX; ++c) S.K_cm[c * nu + r] = Ki[r * NX + c];
        f.arg[0] = out.X.data() + size_t(i) * NX;
        f.arg[1] = Xbar + size_t(i) * NX;
        f.arg[2] = Ubar + size_t(i) * nu;
        f.arg[3] = k + size_t(i) * nu;
        f.arg[9] = s->P_seq + size_t(i) * NX * NX;
        f.arg[14] = s->mult_lo + size_t(i) * NX;
        f.arg[15] = s->mult_hi + size_t(i) * NX;
        f.arg[19] = s->mult_g + size_t(i) * s->ng;
        int st = call(f);
        if (st != 0) {
            solve_message(s, "generated fwd_step returned status %d at knot %d", st, i);
            return DDP_FAIL_INTERNAL;
        }
        std::memcpy(out.X.data() + size_t(i + 1) * NX, S.fwd_x, sizeof S.fwd_x);
        std::memcpy(out.U.data() + size_t(i) * nu, S.fwd_u, sizeof S.fwd_u);
        if (squash) std::memcpy(out.V.data() + size_t(i) * nu, S.fwd_v, sizeof S.fwd_v);
        J += S.fwd_l;
    }
    int st = terminal(s, out.X.data() + size_t(N) * NX, &S.term_l, S.term_x, S.term_xx);
    if (st) return st;
    out.J = J + S.term_l;
    out.finite = std::isfinite(out.J) && all_finite(out.X.data(), out.X.size()) &&
                 all_finite(out.U.data(), size_t(N) * nu);
    return DDP_OK;
}

// DDPSolver.derivatives + terminal: the knot expansion at every knot of the nominal, transposed to
// row-major (model.blocks), and l_f,x / l_f,xx (the latter read as ddp.py reads it: reshape of the
// column-major buffer).
int derivatives(Solver& S, ddp_solve_args* s, const Traj& nom) {
    const int N = s->N, nu = NU_BUILT;
    const bool squash = s->mode == DDP_MODE_SQUASH;
    const ddp_fn& f = s->knot;
    double* o = S.knot_out;
    double* xn = o;
    double* Fx = xn + NX;
    double* Fu = Fx + NX * NX;
    double* l = Fu + NX * nu;
    double* lx = l + 1;
    double* lu = lx + NX;
    double* lxx = lu + nu;
    double* luu = lxx + NX * NX;
    double* lux = luu + nu * nu;
    double* res[9] = {xn, Fx, Fu, l, lx, lu, lxx, luu, lux};
    for (int j = 0; j < 9; ++j) f.res[j] = res[j];
    f.arg[2] = s->p;
    f.arg[3] = &s->dt;
    f.arg[4] = s->x_ref;
    f.arg[6] = s->R;
    f.arg[7] = s->u_ref;
    f.arg[8] = s->x_min;
    f.arg[9] = s->x_max;
    f.arg[12] = &s->rho;
    if (squash) {
        f.arg[13] = s->u_min;
        f.arg[14] = s->u_max;
    }
    const int g_arg = squash ? 15 : 13;  // mult_g, g_on: the knot function's last inputs
    f.arg[g_arg + 1] = s->g_on;
    const double* C = nom.controls(squash);
    for (int i = 0; i < N; ++i) {
        f.arg[0] = nom.X.data() + size_t(i) * NX;
        f.arg[1] = C + size_t(i) * nu;
        f.arg[5] = s->P_seq + size_t(i) * NX * NX;
        f.arg[10] = s->mult_lo + size_t(i) * NX;
        f.arg[11] = s->mult_hi + size_t(i) * NX;
        f.arg[g_arg] = s->mult_g + size_t(i) * s->ng;
        int st = call(f);
        if (st != 0) {
            solve_message(s, "generated knot returned status %d at knot %d", st, i);
            return DDP_FAIL_INTERNAL;
        }
        double* dFx = S.Fx.data() + size_t(i) * NX * NX;
        double* dFu = S.Fu.data() + size_t(i) * NX * nu;
        double* dlxx = S.lxx.data() + size_t(i) * NX * NX;
        double* dluu = S.luu.data() + size_t(i) * nu * nu;
        double* dlux = S.lux.data() + size_t(i) * nu * NX;
        for (int r = 0; r < NX; ++r)
            for (int c = 0; c < NX; ++c) {
                dFx[r * NX + c] = Fx[c * NX + r];
                dlxx[r * NX + c] = lxx[c * NX + r];
            }
        for (int r = 0; r < NX; ++r)
            for (int c = 0; c < nu; ++c) dFu[r * nu + c] = Fu[c * NX + r];
        for (int r = 0; r < nu; ++r) {
            for (int c = 0; c < nu; ++c) dluu[r * nu + c] = luu[c * nu + r];
            for (int c = 0; c < NX; ++c) dlux[r * NX + c] = lux[c * nu + r];
        }
        std::memcpy(S.lx.data() + size_t(i) * NX, lx, sizeof(double) * NX);
        std::memcpy(S.lu.data() + size_t(i) * nu, lu, sizeof(double) * nu);
    }
    return terminal(s, nom.X.data() + size_t(N) * NX, &S.term_l, S.lf_x, S.lf_xx);
}

// backward.BackwardSweep / compiled.CompiledBackwardSweep.__call__ into the scratch gains S.tk, S.tK.
int backward(Solver& S, ddp_solve_args* s, const Traj& nom, double mu, ddp_sweep_args& a) {
    const bool squash = s->mode == DDP_MODE_SQUASH;
    a.N = s->N;
    a.nu = NU_BUILT;
    a.mode = s->mode;
    a.second_order = s->second_order;
    a.qp_route = s->qp_route;
    a.u_min = s->u_min;
    a.u_max = s->u_max;
    a.p = s->p;
    a.dt = s->dt;
    a.hess = s->hess.fn;
    a.hess_arg = s->hess.arg;
    a.hess_res = s->hess.res;
    a.hess_iw = s->hess.iw;
    a.hess_w = s->hess.w;
    a.mu = mu;
    a.F_x = S.Fx.data();
    a.F_u = S.Fu.data();
    a.l_x = S.lx.data();
    a.l_u = S.lu.data();
    a.l_xx = S.lxx.data();
    a.l_uu = S.luu.data();
    a.l_ux = S.lux.data();
    a.X = nom.X.data();
    a.U = nom.controls(squash);
    a.lf_x = S.lf_x;
    a.lf_xx = S.lf_xx;
    a.k = S.tk.data();
    a.K = S.tK.data();
    a.Q_u = S.Qu.data();
    a.Q_uu_reg = S.Quu.data();
    a.Q_ux = S.Qux.data();
    a.fail_knot = -1;
    a.message[0] = '\0';
    int rc = sweep<NU_BUILT>(S.sweep, &a);
    a.fail_reason = rc;
    return rc;
}

// the failures after which ddp.py raises mu and retries (BackwardFailure); the others abort
inline bool retry_with_more_mu(int rc) { return rc != DDP_OK && rc != DDP_FAIL_INVALID_INPUT && rc != DDP_FAIL_INTERNAL; }

struct Schedule {  // Tassa et al. 2012, DDPSolver._increase / _decrease
    const ddp_solve_args* s;
    void increase(double& mu, double& dmu) const {
        dmu = std::max(dmu * s->mu_factor, s->mu_factor);
        mu = std::max(mu * dmu, s->mu_min);
    }
    void decrease(double& mu, double& dmu) const {
        dmu = std::min(dmu / s->mu_factor, 1.0 / s->mu_factor);
        mu = mu * dmu;
        mu = mu >= s->mu_min ? mu : 0.0;
    }
};

// DDPSolver.backward_pass: sweeps, raising mu after each failure. Returns DDP_OK with the gains in
// S.tk/S.tK, 1 when mu passed mu_max (no gains), or an aborting code.
int backward_pass(Solver& S, ddp_solve_args* s, const Traj& nom, double& mu, double& dmu, int& failures,
                  ddp_sweep_args& a) {
    const Schedule sch{s};
    failures = 0;
    while (true) {
        int rc = backward(S, s, nom, mu, a);
        if (rc == DDP_OK) return DDP_OK;
        if (!retry_with_more_mu(rc)) return rc;
        failures += 1;
        sch.increase(mu, dmu);
        if (mu > s->mu_max) return 1;
    }
}

double expected_reduction(const ddp_sweep_args& a, double alpha) { return -(alpha * a.d1 + alpha * alpha * a.d2); }

// DDPSolver.line_search (eq. 2.20). Returns the accepted alpha (> 0) or 0 (none accepted); the trial
// stays in S.trial; expected / actual of the last finite trial.
int line_search(Solver& S, ddp_solve_args* s, const ddp_sweep_args& a, double& alpha_out, double& expected,
                double& actual, bool& accepted) {
    const bool squash = s->mode == DDP_MODE_SQUASH;
    double alpha = 1.0;
    expected = actual = 0.0;
    accepted = false;
    while (alpha >= s->alpha_min) {
        int rc = rollout(S, s, s->x0, S.cur.X.data(), S.cur.controls(squash), S.gk.data(), S.gK.data(), alpha,
                         S.trial);
        if (rc) return rc;
        if (S.trial.finite) {
            expected = expected_reduction(a, alpha);
            actual = S.cur.J - S.trial.J;
            bool ok;
            if (s->line_search == DDP_LS_DECREASE)
                ok = S.trial.J < S.cur.J;
            else if (expected > 0)
                ok = actual / expected > s->accept_ratio;
            else
                ok = actual > 0;
            if (ok) {
                accepted = true;
                alpha_out = alpha;
                return DDP_OK;
            }
        }
        alpha /= 2;
    }
    alpha_out = alpha;
    return DDP_OK;
}

// DDPSolver.small_feedforward: mean over knots of max_j |k_ij| / (|u_ij| + 1) < feedforward_tol
bool small_feedforward(const Solver& S, const ddp_solve_args* s, const double* controls) {
    const int N = s->N, nu = NU_BUILT;
    double sum = 0.0;
    for (int i = 0; i < N; ++i) {
        double m = -INFINITY;
        for (int j = 0; j < nu; ++j) {
            double v = std::abs(S.gk[size_t(i) * nu + j]) / (std::abs(controls[size_t(i) * nu + j]) + 1.0);
            m = std::max(m, v);
        }
        sum += m;
    }
    return sum / N < s->feedforward_tol;
}

bool converged(const ddp_solve_args* s, double J_old, double J_new) {
    return (J_old - J_new) <= s->cost_rtol * std::max(std::abs(J_old), 1e-300);
}

void record(ddp_solve_args* s, int it, double cost, double mu, double alpha, double expected, double actual,
            bool accepted, int failures, int clamped, double tb, double tf) {
    const int j = it - 1;
    s->h_cost[j] = cost;
    s->h_mu[j] = mu;
    s->h_alpha[j] = alpha;
    s->h_expected[j] = expected;
    s->h_actual[j] = actual;
    s->h_accepted[j] = accepted;
    s->h_failures[j] = failures;
    s->h_clamped[j] = clamped;
    s->h_backward_s[j] = tb;
    s->h_forward_s[j] = tf;
    s->n_history = it;
}

void keep_gains(Solver& S) {
    std::swap(S.gk, S.tk);
    std::swap(S.gK, S.tK);
}

int fail_with(ddp_solve_args* s, const ddp_sweep_args& a, int rc) {
    s->fail = a;
    if (s->message[0] == '\0') std::snprintf(s->message, sizeof s->message, "%s", a.message);
    return rc;
}

// The initial trajectory given (s->X_init: the rollout of U_init from x0 the caller already has)
int initial_given(Solver& S, ddp_solve_args* s) {
    const int N = s->N, nu = NU_BUILT;
    if (s->U_applied_init == nullptr) {
        solve_message(s, "X_init is given without U_applied_init");
        return DDP_FAIL_INTERNAL;
    }
    std::memcpy(S.cur.X.data(), s->X_init, sizeof(double) * S.cur.X.size());
    std::memcpy(S.cur.U.data(), s->U_applied_init, sizeof(double) * size_t(N) * nu);
    if (s->mode == DDP_MODE_SQUASH) std::memcpy(S.cur.V.data(), s->U_init, sizeof(double) * size_t(N) * nu);
    S.cur.J = s->J_init;
    S.cur.finite = std::isfinite(S.cur.J) && all_finite(S.cur.X.data(), S.cur.X.size()) &&
                   all_finite(S.cur.U.data(), size_t(N) * nu);
    return DDP_OK;
}

// DDPSolver.solve
int solve(Solver& S, ddp_solve_args* s) {
    const auto t_start = Clock::now();
    const bool squash = s->mode == DDP_MODE_SQUASH;
    const int N = s->N, nu = NU_BUILT;
    const Schedule sch{s};
    s->n_history = 0;
    S.resize(N);
    double mu = s->mu_init, dmu = s->mu_factor_init;
    auto t0 = Clock::now();
    int rc = s->X_init ? initial_given(S, s) :
             rollout(S, s, s->x0, S.zeros_X.data(), s->U_init, S.zeros_k.data(), S.zeros_K.data(), 0.0, S.cur);
    if (rc) return rc;
    double t_fwd = seconds_since(t0);
    if (!S.cur.finite) {
        solve_message(s, "the initial rollout from x0 with U_init is not finite");
        return DDP_SOLVE_NONFINITE_ROLLOUT;
    }
    const double J0 = S.cur.J;
    double t_bwd = 0.0;
    std::fill(S.gk.begin(), S.gk.end(), 0.0);
    std::fill(S.gK.begin(), S.gK.end(), 0.0);
    bool have_D = false;
    int stop = DDP_STOP_MAX_ITERATIONS;
    int it = 0;
    ddp_sweep_args a;
    std::memset(&a, 0, sizeof a);
    while (it < s->max_iterations) {
        it += 1;
        if (s->time_budget_s >= 0 && seconds_since(t_start) > s->time_budget_s) {
            stop = DDP_STOP_TIME_BUDGET;
            break;
        }
        auto tb = Clock::now();
        if (!have_D) {
            rc = derivatives(S, s, S.cur);
            if (rc) return rc;
            have_D = true;
        }
        int failures = 0;
        rc = backward_pass(S, s, S.cur, mu, dmu, failures, a);
        double t_b = seconds_since(tb);
        t_bwd += t_b;
        if (rc == 1) {
            stop = DDP_STOP_MAX_REGULARIZATION;
            record(s, it, S.cur.J, mu, 0.0, 0.0, 0.0, false, failures, 0, t_b, 0.0);
            break;
        }
        if (rc) return fail_with(s, a, rc);
        keep_gains(S);  // gains = back.gains (now in S.gk, S.gK; a later failing sweep writes S.tk, S.tK)
        if (small_feedforward(S, s, S.cur.controls(squash))) {
            stop = DDP_STOP_SMALL_FEEDFORWARD;
            record(s, it, S.cur.J, mu, 0.0, expected_reduction(a, 1.0), 0.0, false, failures, a.n_clamped, t_b, 0.0);
            break;
        }
        auto tf = Clock::now();
        double alpha = 0.0, expected = 0.0, actual = 0.0;
        bool accepted = false;
        rc = line_search(S, s, a, alpha, expected, actual, accepted);
        if (rc) return rc;
        double t_f = seconds_since(tf);
        t_fwd += t_f;
        if (accepted) {
            const double J_old = S.cur.J;
            std::swap(S.cur, S.trial);
            have_D = false;
            record(s, it, S.cur.J, mu, alpha, expected, actual, true, failures, a.n_clamped, t_b, t_f);
            sch.decrease(mu, dmu);
            if (converged(s, J_old, S.cur.J)) {
                stop = DDP_STOP_COST_CONVERGED;
                break;
            }
            continue;
        }
        record(s, it, S.cur.J, mu, 0.0, 0.0, 0.0, false, failures, a.n_clamped, t_b, t_f);
        sch.increase(mu, dmu);
        if (s->stop_on_line_search_failure) {
            stop = DDP_STOP_ALPHA_MIN;
            break;
        }
        if (mu > s->mu_max) {
            stop = DDP_STOP_MAX_REGULARIZATION;
            break;
        }
    }
    if (!have_D && s->final_gains) {  // DDPSolver.final_gains: mu raised locally only
        auto tb = Clock::now();
        rc = derivatives(S, s, S.cur);
        if (rc) return rc;
        double m = mu, dm = dmu;
        while (m <= s->mu_max) {
            rc = backward(S, s, S.cur, m, a);
            if (rc == DDP_OK) {
                keep_gains(S);
                break;
            }
            if (!retry_with_more_mu(rc)) return fail_with(s, a, rc);
            sch.increase(m, dm);
        }
        t_bwd += seconds_since(tb);
    }
    std::memcpy(s->X, S.cur.X.data(), sizeof(double) * S.cur.X.size());
    std::memcpy(s->U, S.cur.U.data(), sizeof(double) * size_t(N) * nu);
    if (squash) std::memcpy(s->V, S.cur.V.data(), sizeof(double) * size_t(N) * nu);
    std::memcpy(s->k, S.gk.data(), sizeof(double) * S.gk.size());
    std::memcpy(s->K, S.gK.data(), sizeof(double) * S.gK.size());
    s->cost = S.cur.J;
    s->initial_cost = J0;
    s->iterations = it;
    s->stop = stop;
    s->mu = std::min(mu, s->mu_max);
    s->mu_factor_out = dmu;
    s->backward_s = t_bwd;
    s->forward_s = t_fwd;
    s->total_s = seconds_since(t_start);
    return DDP_OK;
}

int check_args(const Solver* S, ddp_solve_args* s) {
    if (S == nullptr) {
        solve_message(s, "ddp_solve: null handle");
        return DDP_FAIL_INTERNAL;
    }
    if (s->nu != NU_BUILT || s->nu != S->sweep.nu) {
        solve_message(s, "ddp_solve: nu = %d, the library is built for %d", s->nu, NU_BUILT);
        return DDP_FAIL_INTERNAL;
    }
    if (s->N < 1 || s->mode < DDP_MODE_NONE || s->mode > DDP_MODE_BOXQP || s->max_iterations < 1) {
        solve_message(s, "ddp_solve: bad N = %d, mode = %d or max_iterations = %d", s->N, s->mode, s->max_iterations);
        return DDP_FAIL_INTERNAL;
    }
    if (s->knot.fn == nullptr || s->fwd.fn == nullptr || s->term.fn == nullptr ||
        (s->second_order && s->hess.fn == nullptr)) {
        solve_message(s, "ddp_solve: a generated function is missing");
        return DDP_FAIL_INTERNAL;
    }
    return DDP_OK;
}

}  // namespace

extern "C" {

void* ddp_solver_create(int nu, double eps_abs, int max_iter, char* err, int errlen) {
    auto fail = [&](const char* msg) -> void* {
        if (err != nullptr && errlen > 0) std::snprintf(err, size_t(errlen), "%s", msg);
        return nullptr;
    };
    if (nu != NU_BUILT) return fail("ddp_solver_create: nu differs from the DDP_NU this library was built for");
    if (!(std::isfinite(eps_abs) && eps_abs > 0)) return fail("ddp_solver_create: eps_abs must be finite and > 0");
    if (max_iter < 1) return fail("ddp_solver_create: max_iter must be >= 1");
    try {
        return new Solver(nu, eps_abs, max_iter);
    } catch (const std::exception& e) {
        return fail(e.what());
    } catch (...) {
        return fail("ddp_solver_create: unknown C++ exception");
    }
}

void ddp_solver_destroy(void* handle) { delete static_cast<Solver*>(handle); }

int ddp_solve(void* handle, ddp_solve_args* s) {
    if (s == nullptr) return DDP_FAIL_INTERNAL;
    s->message[0] = '\0';
    Solver* S = static_cast<Solver*>(handle);
    int rc = check_args(S, s);
    if (rc) return rc;
    try {
        return solve(*S, s);
    } catch (const std::exception& e) {
        solve_message(s, "ddp_solve: C++ exception: %s", e.what());
    } catch (...) {
        solve_message(s, "ddp_solve: unknown C++ exception");
    }
    return DDP_FAIL_INTERNAL;
}

int ddp_rollout(void* handle, ddp_solve_args* s, const double* x0, const double* Xbar, const double* Ubar,
                const double* k, const double* K, double alpha, double* X, double* U, double* V, double* J) {
    if (s == nullptr) return DDP_FAIL_INTERNAL;
    s->message[0] = '\0';
    Solver* S = static_cast<Solver*>(handle);
    int rc = check_args(S, s);
    if (rc) return rc;
    try {
        S->resize(s->N);
        rc = rollout(*S, s, x0, Xbar, Ubar, k, K, alpha, S->trial);
        if (rc) return rc;
        std::memcpy(X, S->trial.X.data(), sizeof(double) * S->trial.X.size());
        std::memcpy(U, S->trial.U.data(), sizeof(double) * size_t(s->N) * NU_BUILT);
        if (s->mode == DDP_MODE_SQUASH) std::memcpy(V, S->trial.V.data(), sizeof(double) * size_t(s->N) * NU_BUILT);
        *J = S->trial.J;
        return DDP_OK;
    } catch (const std::exception& e) {
        solve_message(s, "ddp_rollout: C++ exception: %s", e.what());
    } catch (...) {
        solve_message(s, "ddp_rollout: unknown C++ exception");
    }
    return DDP_FAIL_INTERNAL;
}

}  // extern "C"
