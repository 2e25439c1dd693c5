// Compiled DDP backward sweep: a line-by-line port of ddp_runtime/backward.py (BackwardSweep) and of
// the box QP of ddp_runtime/boxqp.py (BoxQPSolver.solve / _polish / free_block_gain).
//
// Compiled once per model size: DDP_NX and DDP_NU (the state and input dimensions) are compile-time
// constants given with -D by codegen/sweep_build.py, which builds one library per (nx, nu) the
// generated models need (g++ -O2 -std=c++17 -fPIC -shared -DNDEBUG -DDDP_NX=.. -DDDP_NU=..) against Eigen from the
// casadi wheel and ProxSuite's header-only dense solver from the proxsuite wheel. The C ABI is in
// ddp_sweep.h. All buffers live in the handle made by ddp_sweep_create(nu, ...): ddp_backward does not
// allocate (ProxSuite's update()/solve() reuse the QP object's storage; the warm start is written into
// results.x directly instead of through solve(x, y, z), whose .eval() would allocate).
//
// What is replicated exactly (same formulas, same order of the tests, same failure knots):
//   * Q expansion (2.7-2.11) + second-order terms from knot_hess / knot_hess_sq called from C;
//   * Q_uu + mu I; nu = 1: "not q > 0" (catches NaN); nu >= 2: Cholesky of the lower triangle that
//     fails iff a pivot is <= 0 (as LAPACK/OpenBLAS potrf behind numpy.linalg.cholesky: NaN passes);
//   * box-QP mode: QP only when the unconstrained k is not strictly inside the box; in the QP,
//     BoxQPSolver's checks (finite / symmetric H, symmetrisation), its Cholesky of sym(H), its own
//     interior shortcut, ProxSuite with the same settings (eps_abs, eps_rel = 0, duality gap
//     eps_abs/10 and 1e-12 relative, max_iter, no preconditioner, objective / s with
//     s = max diag H, warm start from the previous knot's k, equality-constrained guess at the
//     first QP of a sweep), the clamped-set rule, the exact polish with KKT verification and up to
//     _POLISH_ATTEMPTS active sets, the fallback to the clipped answer, free_block_gain;
//   * value update in the general form with the unregularised Q_uu, symmetrised V_xx, the exact
//     first-order adjoint lam for d1, d2, n_clamped, qp_solves, the final non-finite check (knot 0).
//
// qp_route DDP_ROUTE_EXACT ("exact"): at a non-interior knot the polish is first run from the active set of the
// bounds the unconstrained minimiser violates; if that candidate satisfies the KKT conditions
// exactly it is the unique minimiser of the strictly convex QP -- the same answer the polish of
// ProxSuite's active set verifies in boxqp.py -- and ProxSuite is not called. Otherwise (near
// degenerate problems) the ProxSuite route above runs unchanged.

#include "ddp_sweep.h"

#include <Eigen/Core>
#include <proxsuite/proxqp/dense/dense.hpp>

#include <algorithm>
#include <cmath>
#include <cstdarg>
#include <cstdio>
#include <cstring>
#include <exception>
#include <new>

namespace {

namespace pq = proxsuite::proxqp;

#if !defined(DDP_NX) || !defined(DDP_NU)
#error "compile with -DDDP_NX=<nx> -DDDP_NU=<nu> (codegen/sweep_build.py does)"
#endif
constexpr int NX = DDP_NX;
constexpr int NU_BUILT = DDP_NU;
static_assert(NX >= 1 && NU_BUILT >= 1, "sizes must be positive");
constexpr int FAIL_DATA = int(sizeof(ddp_sweep_args::fail_data) / sizeof(double));
static_assert(NU_BUILT * NU_BUILT <= FAIL_DATA && 2 * NU_BUILT <= FAIL_DATA, "fail_data too small for nu");
constexpr double DUALITY_GAP_REL = 1e-12;        // boxqp.DUALITY_GAP_REL
constexpr double DUALITY_GAP_ABS_FACTOR = 0.1;   // boxqp.DUALITY_GAP_ABS_FACTOR
constexpr int POLISH_ATTEMPTS = 3;               // boxqp._POLISH_ATTEMPTS
constexpr double SYMMETRY_RTOL = 1e-9;           // boxqp.SYMMETRY_RTOL
constexpr double ACTIVE_TOL = 1e-9;              // BoxQPSolver(active_tol=1e-9)
constexpr int ABI_VERSION = 7;


// Row-major storage of the numpy arrays (Eigen wants column vectors col-major, row vectors row-major;
// for a single row or column both layouts are the same memory).
template <int R, int C>
using RM = Eigen::Matrix<double, R, C, (C == 1 && R != 1) ? Eigen::ColMajor : Eigen::RowMajor>;
// Column-major storage of the CasADi outputs.
template <int R, int C>
using CM = Eigen::Matrix<double, R, C, (R == 1 && C != 1) ? Eigen::RowMajor : Eigen::ColMajor>;
template <int R, int C>
using MapRM = Eigen::Map<const RM<R, C>>;
template <int R, int C>
using MapCM = Eigen::Map<const CM<R, C>>;

using VecX = Eigen::Matrix<double, NX, 1>;
using MatXX = Eigen::Matrix<double, NX, NX>;

void set_message(ddp_sweep_args* a, const char* fmt, ...) __attribute__((format(printf, 2, 3)));
void set_message(ddp_sweep_args* a, const char* fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    std::vsnprintf(a->message, sizeof(a->message), fmt, ap);
    va_end(ap);
}

// ---------------------------------------------------------------------------------------------
// Small dense Cholesky (n <= nu) with numpy.linalg.cholesky's failure rule (pivot <= 0; NaN passes)
// and numpy's cho_solve = solve(L', solve(L, b)) by forward / back substitution.
// ---------------------------------------------------------------------------------------------
template <int N>
struct Chol {
    double L[N][N] = {};
    int n = N;

    // A: symmetric, only the lower triangle (and diagonal) is read; idx: which rows/cols of A.
    template <class M>
    bool factor(const M& A, const int* idx, int m) {
        if (m < 0 || m > N) return false;  // never: m <= N by construction (and gcc then sees the bound)
        n = m;
        for (int j = 0; j < m; ++j) {
            double ajj = A(idx[j], idx[j]);
            for (int p = 0; p < j; ++p) ajj -= L[j][p] * L[j][p];
            if (ajj <= 0.0) return false;
            L[j][j] = std::sqrt(ajj);
            for (int i = j + 1; i < m; ++i) {
                double aij = A(idx[i], idx[j]);
                for (int p = 0; p < j; ++p) aij -= L[i][p] * L[j][p];
                L[i][j] = aij / L[j][j];
            }
        }
        return true;
    }
    template <class M>
    bool factor(const M& A) {
        int idx[N];
        for (int j = 0; j < N; ++j) idx[j] = j;
        return factor(A, idx, N);
    }
    bool finite() const {
        const int m = n < N ? n : N;
        for (int i = 0; i < m; ++i)
            for (int j = 0; j <= i; ++j)
                if (!std::isfinite(L[i][j])) return false;
        return true;
    }
    // b (length n, stride `stride`) <- (L L')^{-1} b
    void solve(double* b, int stride = 1) const {
        const int m = n < N ? n : N;
        for (int i = 0; i < m; ++i) {
            double s = b[i * stride];
            for (int p = 0; p < i; ++p) s -= L[i][p] * b[p * stride];
            b[i * stride] = s / L[i][i];
        }
        for (int i = m - 1; i >= 0; --i) {
            double s = b[i * stride];
            for (int p = i + 1; p < m; ++p) s -= L[p][i] * b[p * stride];
            b[i * stride] = s / L[i][i];
        }
    }
};

// ---------------------------------------------------------------------------------------------
// The handle: one ProxSuite QP object (dimension nu, box constraints) and all buffers.
// ---------------------------------------------------------------------------------------------
struct Sweep {
    int nu;
    double eps_abs;
    int max_iter;
    double eps_gap_abs;
    double bound_tol;
    pq::dense::QP<double> qp;
    Eigen::MatrixXd Hq;   // H / s handed to ProxSuite
    Eigen::VectorXd gq, lq, uq;
    double hxx[NX * NX];
    double huu[NU_BUILT * NU_BUILT];
    double hux[NU_BUILT * NX];

    Sweep(int nu_, double eps, int iters)
        : nu(nu_), eps_abs(eps), max_iter(iters), eps_gap_abs(DUALITY_GAP_ABS_FACTOR * eps),
          bound_tol(std::sqrt(DUALITY_GAP_ABS_FACTOR * eps)), qp(nu_, 0, 0, true),
          Hq(Eigen::MatrixXd::Identity(nu_, nu_)), gq(Eigen::VectorXd::Zero(nu_)),
          lq(Eigen::VectorXd::Constant(nu_, -1.0)), uq(Eigen::VectorXd::Constant(nu_, 1.0)) {
        auto& st = qp.settings;
        st.eps_abs = eps_abs;
        st.eps_rel = 0.0;
        st.max_iter = max_iter;
        st.check_duality_gap = true;
        st.eps_duality_gap_abs = eps_gap_abs;
        st.eps_duality_gap_rel = DUALITY_GAP_REL;
        st.verbose = false;
        st.compute_timings = false;
        st.initial_guess = pq::InitialGuessStatus::EQUALITY_CONSTRAINED_INITIAL_GUESS;
        // dummy init (identity preconditioner kept by every update), as BoxQPSolver.__init__
        qp.init(pq::dense::MatRef<double>(Hq), pq::dense::VecRef<double>(gq), proxsuite::nullopt,
                proxsuite::nullopt, proxsuite::nullopt, proxsuite::nullopt, proxsuite::nullopt,
                pq::dense::VecRef<double>(lq), pq::dense::VecRef<double>(uq),
                /*compute_preconditioner=*/false);
        std::memset(hxx, 0, sizeof hxx);
        std::memset(huu, 0, sizeof huu);
        std::memset(hux, 0, sizeof hux);
    }
};

template <int NU>
struct Types {
    using VecU = Eigen::Matrix<double, NU, 1>;
    using MatUU = Eigen::Matrix<double, NU, NU>;  // col-major working copy
    using MatUX = RM<NU, NX>;
};

// boxqp._polish for one candidate active set; returns true with (d, at_up, at_lo) on a verified set.
template <int NU>
bool polish(const typename Types<NU>::MatUU& H, const typename Types<NU>::VecU& g,
            const typename Types<NU>::VecU& lo, const typename Types<NU>::VecU& hi, bool* at_up,
            bool* at_lo, typename Types<NU>::VecU& d_out) {
    using VecU = typename Types<NU>::VecU;
    unsigned seen[POLISH_ATTEMPTS];
    int n_seen = 0;
    bool up[NU], dn[NU];
    for (int j = 0; j < NU; ++j) {
        up[j] = at_up[j];
        dn[j] = at_lo[j];
    }
    for (int attempt = 0; attempt < POLISH_ATTEMPTS; ++attempt) {
        unsigned key = 0;
        for (int j = 0; j < NU; ++j) key |= (unsigned(up[j]) << j) | (unsigned(dn[j]) << (NU + j));
        for (int s = 0; s < n_seen; ++s)
            if (seen[s] == key) return false;
        seen[n_seen++] = key;
        bool fr[NU];
        int fidx[NU], cidx[NU], nf = 0, nc = 0;
        VecU d;
        for (int j = 0; j < NU; ++j) {
            fr[j] = !(up[j] || dn[j]);
            d[j] = up[j] ? hi[j] : (dn[j] ? lo[j] : 0.0);
            if (fr[j]) fidx[nf++] = j;
            else cidx[nc++] = j;
        }
        if (nf > 0) {
            double rhs[NU];
            for (int a = 0; a < nf; ++a) {
                double hc = 0.0;  // (H[f, c] @ d[c])_a; 0 when nothing is clamped
                for (int b = 0; b < nc; ++b) hc += H(fidx[a], cidx[b]) * d[cidx[b]];
                rhs[a] = -g[fidx[a]] - hc;
            }
            Chol<NU> L;
            if (!L.factor(H, fidx, nf)) return false;
            L.solve(rhs);
            for (int a = 0; a < nf; ++a) d[fidx[a]] = rhs[a];
        }
        if (!d.allFinite()) return false;
        VecU z = -(H * d + g);
        bool over = false, under = false, wrong = false;
        bool o[NU], u[NU], w[NU];
        for (int j = 0; j < NU; ++j) {
            if (fr[j]) z[j] = 0.0;
            o[j] = fr[j] && d[j] > hi[j];
            u[j] = fr[j] && d[j] < lo[j];
            w[j] = (up[j] && z[j] < 0.0) || (dn[j] && z[j] > 0.0);
            over |= o[j];
            under |= u[j];
            wrong |= w[j];
        }
        if (!(over || under || wrong)) {
            d_out = d;
            for (int j = 0; j < NU; ++j) {
                at_up[j] = up[j];
                at_lo[j] = dn[j];
            }
            return true;
        }
        for (int j = 0; j < NU; ++j) {
            up[j] = (up[j] && !w[j]) || o[j];
            dn[j] = (dn[j] && !w[j]) || u[j];
        }
    }
    return false;
}

template <int NU>
void copy_matrix(double* dst, const typename Types<NU>::MatUU& M, int m, const int* idx) {
    for (int r = 0; r < m; ++r)
        for (int c = 0; c < m; ++c) dst[r * m + c] = M(idx[r], idx[c]);
}

// BoxQPSolver._hessian: finite, symmetric to SYMMETRY_RTOL; returns sym(H).
template <int NU>
int check_hessian(ddp_sweep_args* a, const typename Types<NU>::MatUU& H, typename Types<NU>::MatUU& Hs) {
    if (!H.allFinite()) {
        set_message(a, "H must be finite");
        return DDP_FAIL_INVALID_INPUT;
    }
    double asym = (H - H.transpose()).cwiseAbs().maxCoeff();
    double scale = std::max(1.0, H.cwiseAbs().maxCoeff());
    if (asym > SYMMETRY_RTOL * scale) {
        set_message(a, "H must be symmetric (max |H - H'| = %.3e)", asym);
        return DDP_FAIL_INVALID_INPUT;
    }
    typename Types<NU>::MatUU Ht = H.transpose();
    Hs = 0.5 * (H + Ht);
    return DDP_OK;
}

// BoxQPSolver.free_block_gain (after its own _hessian / Q_ux checks).
template <int NU>
int free_block_gain(ddp_sweep_args* a, const typename Types<NU>::MatUU& Hs,
                    const typename Types<NU>::MatUX& Qux, const bool* fr, typename Types<NU>::MatUX& K) {
    if (!Qux.allFinite()) {
        set_message(a, "Q_ux must be finite");
        return DDP_FAIL_INVALID_INPUT;
    }
    K.setZero();
    int fidx[NU], nf = 0;
    for (int j = 0; j < NU; ++j)
        if (fr[j]) fidx[nf++] = j;
    if (nf == 0) return DDP_OK;
    Chol<NU> L;
    if (!L.factor(Hs, fidx, nf)) {
        copy_matrix<NU>(a->fail_data, Hs, nf, fidx);
        a->fail_status = nf;
        return DDP_FAIL_QP_FREE_NOT_PD;
    }
    if (!L.finite()) return DDP_FAIL_QP_FREE_NONFINITE;
    for (int c = 0; c < NX; ++c) {
        double col[NU];
        for (int r = 0; r < nf; ++r) col[r] = Qux(fidx[r], c);
        L.solve(col);
        for (int r = 0; r < nf; ++r) K(fidx[r], c) = -col[r];
    }
    return DDP_OK;
}

// The QP branch of backward.py: BoxQPSolver.solve + free_block_gain at one knot.
template <int NU>
int box_qp(Sweep& S, ddp_sweep_args* a, const typename Types<NU>::MatUU& Quu_reg,
           const typename Types<NU>::VecU& g, const typename Types<NU>::MatUX& Qux,
           const typename Types<NU>::VecU& lo, const typename Types<NU>::VecU& hi,
           const typename Types<NU>::VecU* x0, typename Types<NU>::VecU& kk, typename Types<NU>::MatUX& KK,
           bool& used_qp, bool& clamped) {
    using VecU = typename Types<NU>::VecU;
    using MatUU = typename Types<NU>::MatUU;
    MatUU H;
    int rc = check_hessian<NU>(a, Quu_reg, H);
    if (rc) return rc;
    if (!g.allFinite()) {
        set_message(a, "g must be finite");
        return DDP_FAIL_INVALID_INPUT;
    }
    if (!lo.allFinite() || !hi.allFinite()) {
        set_message(a, "lower and upper must be finite");
        return DDP_FAIL_INVALID_INPUT;
    }
    for (int j = 0; j < NU; ++j)
        if (lo[j] > hi[j]) {
            set_message(a, "lower > upper at index %d: lower=%g, upper=%g", j, lo[j], hi[j]);
            return DDP_FAIL_INVALID_INPUT;
        }
    if (x0 != nullptr && !x0->allFinite()) {
        set_message(a, "warm_start must be finite");
        return DDP_FAIL_INVALID_INPUT;
    }
    Chol<NU> L;
    if (!L.factor(H)) {
        int idx[NU];
        for (int j = 0; j < NU; ++j) idx[j] = j;
        copy_matrix<NU>(a->fail_data, H, NU, idx);
        a->fail_status = NU;
        return DDP_FAIL_QP_H_NOT_PD;
    }
    if (!L.finite()) return DDP_FAIL_QP_H_NONFINITE;
    // skip_interior: -H^{-1} g strictly inside the box is the exact answer
    VecU d = g;
    L.solve(d.data());
    d = -d;
    bool fr[NU], at_up[NU], at_lo[NU];
    if (d.allFinite() && (lo.array() < d.array()).all() && (d.array() < hi.array()).all()) {
        for (int j = 0; j < NU; ++j) fr[j] = true;
        kk = d;
        used_qp = false;
        clamped = false;
        return free_block_gain<NU>(a, H, Qux, fr, KK);
    }
    bool solved = false;
    if (a->qp_route == DDP_ROUTE_EXACT && d.allFinite()) {
        for (int j = 0; j < NU; ++j) {
            at_up[j] = d[j] > hi[j];
            at_lo[j] = d[j] < lo[j];
        }
        VecU dp;
        if (polish<NU>(H, g, lo, hi, at_up, at_lo, dp)) {
            d = dp;
            solved = true;
        }
    }
    if (!solved) {
        // ProxSuite on (H/s, g/s) with the box, warm-started (primal) from the previous knot's k
        double s = H.diagonal().maxCoeff();
        auto& qp = S.qp;
        qp.settings.initial_guess = x0 == nullptr ? pq::InitialGuessStatus::EQUALITY_CONSTRAINED_INITIAL_GUESS
                                                  : pq::InitialGuessStatus::WARM_START;
        for (int r = 0; r < NU; ++r) {
            for (int c = 0; c < NU; ++c) S.Hq(r, c) = H(r, c) / s;
            S.gq[r] = g[r] / s;
            S.lq[r] = lo[r];
            S.uq[r] = hi[r];
        }
        qp.update(pq::dense::MatRef<double>(S.Hq), pq::dense::VecRef<double>(S.gq), proxsuite::nullopt,
                  proxsuite::nullopt, proxsuite::nullopt, proxsuite::nullopt, proxsuite::nullopt,
                  pq::dense::VecRef<double>(S.lq), pq::dense::VecRef<double>(S.uq),
                  /*update_preconditioner=*/false);
        if (x0 != nullptr) {
            // what solve(x0, nullopt, nullopt) does (dense::warm_start), without its allocating .eval()
            for (int j = 0; j < NU; ++j) qp.results.x[j] = (*x0)[j];
        }
        qp.solve();
        a->proxsuite_solves += 1;
        const auto& info = qp.results.info;
        a->proxsuite_iterations += int(info.iter);
        if (info.status != pq::QPSolverOutput::PROXQP_SOLVED) {
            a->fail_status = int(info.status);
            a->fail_iter = int(info.iter);
            a->fail_data[0] = info.pri_res;
            a->fail_data[1] = info.dua_res;
            a->fail_data[2] = info.duality_gap;
            return DDP_FAIL_QP_STATUS;
        }
        VecU x, z;
        const Eigen::Index nz = qp.results.z.size();
        for (int j = 0; j < NU; ++j) {
            x[j] = qp.results.x[j];
            z[j] = qp.results.z[nz - NU + j] * s;
        }
        if (!(x.allFinite() && z.allFinite())) {
            for (int j = 0; j < NU; ++j) {
                a->fail_data[j] = x[j];
                a->fail_data[NU + j] = z[j];
            }
            return DDP_FAIL_QP_NONFINITE;
        }
        const double ztol = ACTIVE_TOL * s;
        for (int j = 0; j < NU; ++j) {
            d[j] = std::min(std::max(x[j], lo[j]), hi[j]);  // np.clip
            at_up[j] = z[j] > ztol && (hi[j] - d[j] <= S.bound_tol * std::max(1.0, std::fabs(hi[j])));
            at_lo[j] = z[j] < -ztol && (d[j] - lo[j] <= S.bound_tol * std::max(1.0, std::fabs(lo[j])));
        }
        VecU dp;
        if (polish<NU>(H, g, lo, hi, at_up, at_lo, dp)) d = dp;
    }
    clamped = false;
    for (int j = 0; j < NU; ++j) {
        if (at_up[j]) d[j] = hi[j];
        else if (at_lo[j]) d[j] = lo[j];
        fr[j] = !(at_up[j] || at_lo[j]);
        clamped |= !fr[j];
    }
    kk = d;
    used_qp = true;
    return free_block_gain<NU>(a, H, Qux, fr, KK);
}

template <int NU>
int sweep(Sweep& S, ddp_sweep_args* a) {
    using VecU = typename Types<NU>::VecU;
    using MatUU = typename Types<NU>::MatUU;
    using MatUX = typename Types<NU>::MatUX;
    const int N = a->N;
    const bool boxqp = a->mode == DDP_MODE_BOXQP;
    const bool second = a->second_order != 0;
    const double mu = a->mu;
    a->d1 = a->d2 = 0.0;
    a->n_clamped = a->qp_solves = a->proxsuite_solves = a->proxsuite_iterations = 0;
    a->fail_knot = -1;
    a->fail_reason = a->fail_status = a->fail_iter = 0;
    a->message[0] = '\0';

    VecX Vx = Eigen::Map<const VecX>(a->lf_x);
    VecX lam = Vx;
    MatXX Vxx = MapRM<NX, NX>(a->lf_xx);
    double d1 = 0.0, d2 = 0.0;
    int n_clamped = 0, qp_solves = 0;
    VecU k_prev = VecU::Zero();
    bool has_prev = false;
    Eigen::Map<const VecU> umin(a->u_min), umax(a->u_max);
    double dt = a->dt;

    for (int i = N - 1; i >= 0; --i) {
        MapRM<NX, NX> Fx(a->F_x + NX * NX * i);
        MapRM<NX, NU> Fu(a->F_u + NX * NU * i);
        Eigen::Map<const VecX> lx(a->l_x + NX * i);
        Eigen::Map<const VecU> lu(a->l_u + NU * i);
        MapRM<NX, NX> lxx(a->l_xx + NX * NX * i);
        MapRM<NU, NU> luu(a->l_uu + NU * NU * i);
        MapRM<NU, NX> lux(a->l_ux + NU * NX * i);

        VecX Qx = lx + Fx.transpose() * Vx;                          // (2.7)
        VecU Qu = lu + Fu.transpose() * Vx;                          // (2.8)
        MatXX VxxFx = Vxx * Fx;
        MatXX Qxx = lxx + Fx.transpose() * VxxFx;                    // (2.9)
        MatUX FuTVxx = Fu.transpose() * Vxx;
        MatUU Quu = luu + FuTVxx * Fu;                               // (2.10)
        MatUX Qux = lux + Fu.transpose() * VxxFx;                    // (2.11), transposed
        if (second) {
            const double** arg = a->hess_arg;
            double** res = a->hess_res;
            arg[0] = a->X + NX * i;
            arg[1] = a->U + NU * i;
            arg[2] = a->p;
            arg[3] = &dt;
            arg[4] = Vx.data();
            if (a->mode == DDP_MODE_SQUASH) {
                arg[5] = a->u_min;
                arg[6] = a->u_max;
            }
            res[0] = S.hxx;
            res[1] = S.huu;
            res[2] = S.hux;
            int st = a->hess(arg, res, a->hess_iw, a->hess_w, 0);
            if (st != 0) {
                a->fail_knot = i;
                set_message(a, "generated knot_hess returned status %d", st);
                return DDP_FAIL_INTERNAL;
            }
            Qxx += MapCM<NX, NX>(S.hxx);
            Quu += MapCM<NU, NU>(S.huu);
            Qux += MapCM<NU, NX>(S.hux);
        }
        MatUU Quu_reg = Quu + mu * MatUU::Identity();              // (2.19)
        VecU kk;
        MatUX KK;
        if (NU == 1) {
            const double q = Quu_reg(0, 0);
            if (!(q > 0)) {
                a->fail_knot = i;
                a->fail_data[0] = q;
                return DDP_FAIL_QUU_NOT_POSITIVE;
            }
            kk = -Qu / q;
            KK = -Qux / q;
        } else {
            Chol<NU> L;
            if (!L.factor(Quu_reg)) {
                a->fail_knot = i;
                return DDP_FAIL_QUU_NOT_PD;
            }
            VecU sq = Qu;
            L.solve(sq.data());
            kk = -sq;
            MatUX sx = Qux;
            for (int c = 0; c < NX; ++c) L.solve(sx.data() + c, NX);  // row-major: column c has stride NX
            KK = -sx;
        }
        if (boxqp) {
            VecU lo = umin - Eigen::Map<const VecU>(a->U + NU * i);
            VecU hi = umax - Eigen::Map<const VecU>(a->U + NU * i);
            if (!((kk.array() > lo.array()).all() && (kk.array() < hi.array()).all())) {
                bool used_qp = false, clamped = false;
                int rc = box_qp<NU>(S, a, Quu_reg, Qu, Qux, lo, hi, has_prev ? &k_prev : nullptr, kk, KK,
                                    used_qp, clamped);
                if (rc) {
                    a->fail_knot = i;
                    return rc;
                }
                qp_solves += used_qp;
                n_clamped += clamped;
            }
        }
        k_prev = kk;
        has_prev = true;
        // value update, general form, unregularised Q_uu
        VecU Quukk = Quu * kk;
        VecX Vx_new = Qx + KK.transpose() * Quukk + KK.transpose() * Qu + Qux.transpose() * kk;
        MatUX QuuK = Quu * KK;
        MatXX Vxx_new = Qxx + KK.transpose() * QuuK + KK.transpose() * Qux + Qux.transpose() * KK;
        MatXX Vxx_t = Vxx_new.transpose();
        Vxx = 0.5 * (Vxx_new + Vxx_t);
        Vx = Vx_new;
        VecU Qu_lin = lu + Fu.transpose() * lam;
        VecX lam_new = lx + Fx.transpose() * lam + KK.transpose() * Qu_lin;
        lam = lam_new;
        d1 += kk.dot(Qu_lin);
        RM<1, NU> kQ = kk.transpose() * Quu;
        d2 += 0.5 * kQ.dot(kk.transpose());

        Eigen::Map<VecU>(a->k + NU * i) = kk;
        Eigen::Map<MatUX>(a->K + NU * NX * i) = KK;
        Eigen::Map<VecU>(a->Q_u + NU * i) = Qu;
        Eigen::Map<RM<NU, NU>>(a->Q_uu_reg + NU * NU * i) = Quu_reg;
        Eigen::Map<MatUX>(a->Q_ux + NU * NX * i) = Qux;
    }
    a->d1 = d1;
    a->d2 = d2;
    a->n_clamped = n_clamped;
    a->qp_solves = qp_solves;
    for (long j = 0; j < long(N) * NU; ++j)
        if (!std::isfinite(a->k[j])) {
            a->fail_knot = 0;
            return DDP_FAIL_NONFINITE_GAINS;
        }
    for (long j = 0; j < long(N) * NU * NX; ++j)
        if (!std::isfinite(a->K[j])) {
            a->fail_knot = 0;
            return DDP_FAIL_NONFINITE_GAINS;
        }
    return DDP_OK;
}

}  // namespace

extern "C" {

int ddp_sweep_abi_version(void) { return ABI_VERSION; }
int ddp_sweep_nx(void) { return NX; }
int ddp_sweep_nu(void) { return NU_BUILT; }

void* ddp_sweep_create(int nu, double eps_abs, int max_iter, char* err, int errlen) {
    auto fail = [&](const char* msg) -> void* {
        if (err != nullptr && errlen > 0) std::snprintf(err, size_t(errlen), "%s", msg);
        return nullptr;
    };
    if (nu != NU_BUILT) return fail("ddp_sweep_create: nu differs from the DDP_NU this library was built for");
    if (!(std::isfinite(eps_abs) && eps_abs > 0)) return fail("ddp_sweep_create: eps_abs must be finite and > 0");
    if (max_iter < 1) return fail("ddp_sweep_create: max_iter must be >= 1");
    try {
        return new Sweep(nu, eps_abs, max_iter);
    } catch (const std::exception& e) {
        return fail(e.what());
    } catch (...) {
        return fail("ddp_sweep_create: unknown C++ exception");
    }
}

void ddp_sweep_destroy(void* handle) { delete static_cast<Sweep*>(handle); }

int ddp_backward(void* handle, ddp_sweep_args* a) {
    if (a == nullptr) return DDP_FAIL_INTERNAL;
    a->fail_knot = -1;
    a->fail_reason = DDP_OK;
    a->message[0] = '\0';
    Sweep* S = static_cast<Sweep*>(handle);
    int rc = DDP_OK;
    if (S == nullptr) {
        set_message(a, "ddp_backward: null handle");
        rc = DDP_FAIL_INTERNAL;
    } else if (a->nu != S->nu) {
        set_message(a, "ddp_backward: args.nu = %d but the handle was made for nu = %d", a->nu, S->nu);
        rc = DDP_FAIL_INTERNAL;
    } else if (a->N < 1 || a->mode < DDP_MODE_NONE || a->mode > DDP_MODE_BOXQP) {
        set_message(a, "ddp_backward: bad N = %d or mode = %d", a->N, a->mode);
        rc = DDP_FAIL_INTERNAL;
    } else if (a->second_order && (a->hess == nullptr || a->hess_arg == nullptr || a->hess_res == nullptr)) {
        set_message(a, "ddp_backward: second_order needs the knot_hess function and its buffers");
        rc = DDP_FAIL_INTERNAL;
    } else {
        try {
            rc = sweep<NU_BUILT>(*S, a);
        } catch (const std::exception& e) {
            set_message(a, "ddp_backward: C++ exception: %s", e.what());
            rc = DDP_FAIL_INTERNAL;
        } catch (...) {
            set_message(a, "ddp_backward: unknown C++ exception");
            rc = DDP_FAIL_INTERNAL;
        }
    }
    a->fail_reason = rc;
    return rc;
}

}  // extern "C"
