/* C ABI of the compiled DDP backward sweep (codegen/sweep/backward_sweep.cpp).
 *
 * Plain C declarations only (no preprocessor logic inside the declarations): ddp_runtime/compiled.py
 * hands the text between the BEGIN/END markers to cffi's cdef.
 *
 * Array layout: every array is C-contiguous (row-major) float64, knot index first, exactly the
 * numpy arrays of ddp_runtime.model.HorizonDerivatives and of backward.BackwardResult:
 *   F_x (N,nx,nx)  F_u (N,nx,nu)  l_x (N,nx)  l_u (N,nu)  l_xx (N,nx,nx)  l_uu (N,nu,nu)  l_ux (N,nu,nx)
 *   X (>=N,nx)     U (N,nu) (V in squash mode)             lf_x (nx)  lf_xx (nx,nx)
 *   outputs k (N,nu)  K (N,nu,nx)  Q_u (N,nu)  Q_uu_reg (N,nu,nu)  Q_ux (N,nu,nx)
 * nx and nu are compile-time constants of each library (ddp_sweep_nx(), ddp_sweep_nu()).
 * The input modes and failure codes below are the one definition of them: the C++ uses these
 * enums and ddp_runtime/compiled.py reads them from this block through cffi.
 * The generated knot_hess / knot_hess_sq (CasADi signature) is called from C with
 * arg = [x_i, u_i, p, &dt, V_x(, u_min, u_max)] and column-major outputs H_xx, H_uu, H_ux.
 */
#ifndef DDP_SWEEP_H
#define DDP_SWEEP_H
#ifdef __cplusplus
extern "C" {
#endif
/* BEGIN CDEF */
enum ddp_mode { DDP_MODE_NONE = 0, DDP_MODE_CLAMP = 1, DDP_MODE_SQUASH = 2, DDP_MODE_BOXQP = 3 };
enum ddp_qp_route { DDP_ROUTE_PROXSUITE = 0, DDP_ROUTE_EXACT = 1 };
/* fail_reason codes; ddp_backward returns the code (0 = success), fail_knot names the knot */
enum ddp_fail {
    DDP_OK = 0,
    DDP_FAIL_QUU_NOT_POSITIVE = 1,  /* nu = 1: Q_uu + mu I <= 0 or NaN; fail_data[0] = q          */
    DDP_FAIL_QUU_NOT_PD = 2,        /* nu >= 2: Cholesky of Q_uu + mu I failed                    */
    DDP_FAIL_QP_H_NOT_PD = 3,       /* box QP: Cholesky of sym(H) failed; fail_data = H (nu x nu) */
    DDP_FAIL_QP_H_NONFINITE = 4,    /* box QP: Cholesky factor of H not finite                    */
    DDP_FAIL_QP_FREE_NOT_PD = 5,    /* box QP: free block H_ff not PD; fail_data = H_ff           */
    DDP_FAIL_QP_FREE_NONFINITE = 6, /* box QP: Cholesky factor of H_ff not finite                 */
    DDP_FAIL_QP_STATUS = 7,         /* ProxSuite status != SOLVED; fail_status, fail_iter, fail_data[0..2] = pri, dua, gap */
    DDP_FAIL_QP_NONFINITE = 8,      /* ProxSuite answer not finite; fail_data = x (nu), z (nu)     */
    DDP_FAIL_NONFINITE_GAINS = 9,   /* reported at knot 0, after the sweep, as backward.py        */
    DDP_FAIL_INVALID_INPUT = 10,    /* what boxqp.py raises ValueError for; message                */
    DDP_FAIL_INTERNAL = 11          /* bad arguments / C++ exception; message                     */
};
typedef int (*ddp_casadi_fn)(const double** arg, double** res, long long* iw, double* w, int mem);

typedef struct ddp_sweep_args {
    /* problem (set once) */
    int N;
    int nu;
    int mode;           /* enum ddp_mode */
    int second_order;   /* 1: full DDP (knot_hess terms), 0: iLQR */
    int qp_route;       /* enum ddp_qp_route. PROXSUITE: ProxSuite at every non-interior knot (as
                           boxqp.py); EXACT: exact active-set candidate first, ProxSuite only if it
                           does not verify */
    const double* u_min;    /* (nu) */
    const double* u_max;    /* (nu) */
    const double* p;        /* knot_hess parameter vector */
    double dt;
    ddp_casadi_fn hess;     /* knot_hess (modes none/clamp/boxqp) or knot_hess_sq (squash); NULL for iLQR */
    const double** hess_arg;    /* >= hess_sz_arg entries (>= 5, >= 7 for knot_hess_sq) */
    double** hess_res;          /* >= hess_sz_res entries (>= 3) */
    long long* hess_iw;
    double* hess_w;
    /* per call: inputs */
    double mu;
    const double* F_x;
    const double* F_u;
    const double* l_x;
    const double* l_u;
    const double* l_xx;
    const double* l_uu;
    const double* l_ux;
    const double* X;
    const double* U;
    const double* lf_x;
    const double* lf_xx;
    /* outputs (arrays preallocated by the caller) */
    double* k;
    double* K;
    double* Q_u;
    double* Q_uu_reg;
    double* Q_ux;
    double d1;
    double d2;
    int n_clamped;
    int qp_solves;          /* knots whose box QP was solved (not the interior shortcut): boxqp.py's count */
    int proxsuite_solves;   /* of those, ProxSuite calls actually made */
    int proxsuite_iterations;
    /* failure (return value != 0) */
    int fail_knot;
    int fail_reason;        /* DDP_FAIL_* below */
    int fail_status;        /* ProxSuite QPSolverOutput */
    int fail_iter;
    double fail_data[64];   /* >= nu * nu and >= 2 nu (checked at compile time) */
    char message[256];
} ddp_sweep_args;

int ddp_sweep_abi_version(void);
int ddp_sweep_nx(void);
int ddp_sweep_nu(void);
void* ddp_sweep_create(int nu, double eps_abs, int max_iter, char* err, int errlen);
void ddp_sweep_destroy(void* handle);
int ddp_backward(void* handle, ddp_sweep_args* a);
/* END CDEF */


#ifdef __cplusplus
}
#endif
#endif
