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

/* ---- the whole solve (codegen/sweep/ddp_solve.cpp): ddp_runtime/ddp.py DDPSolver.solve in one call ---- */
enum ddp_stop {
    DDP_STOP_MAX_ITERATIONS = 0, DDP_STOP_COST_CONVERGED = 1, DDP_STOP_SMALL_FEEDFORWARD = 2,
    DDP_STOP_ALPHA_MIN = 3, DDP_STOP_MAX_REGULARIZATION = 4, DDP_STOP_TIME_BUDGET = 5
};
enum ddp_line_search { DDP_LS_EXPECTED_REDUCTION = 0, DDP_LS_DECREASE = 1 };
/* ddp_solve's own return codes (besides DDP_OK and the DDP_FAIL_INVALID_INPUT / DDP_FAIL_INTERNAL of
   the sweep, which abort the solve; the sweep's other failures raise mu as in ddp.py) */
enum ddp_solve_fail { DDP_SOLVE_NONFINITE_ROLLOUT = 20 };

/* One generated function (CasADi signature): its pointer, arg / res pointer arrays of at least its
   sz_arg / sz_res entries and its iw / w work arrays. The caller binds the ports by name and
   passes them in the order ddp_solve.cpp documents for each function. */
typedef struct ddp_fn {
    ddp_casadi_fn fn;
    const double** arg;
    double** res;
    long long* iw;
    double* w;
} ddp_fn;

typedef struct ddp_solve_args {
    /* problem (set once; the arrays stay owned by the caller) */
    int N;
    int nu;
    int mode;               /* enum ddp_mode */
    int second_order;
    int qp_route;           /* enum ddp_qp_route */
    const double* u_min;    /* (nu) problem bounds: box QP, squash */
    const double* u_max;
    const double* roll_min; /* (nu) what the rollout clamps to (+-inf for mode none) or squashes into */
    const double* roll_max;
    const double* p;        /* parameter vector */
    double dt;
    const double* x_ref;    /* (nx) */
    const double* u_ref;    /* (nu) the cost's control reference (v_ref = S^-1(u_ref) in squash mode) */
    const double* x_min;    /* (nx) state bounds (+-inf: none) of the augmented-Lagrangian term (codegen/cost.py) */
    const double* x_max;
    const double* mult_lo;  /* (N+1, nx) their multipliers per knot (knot N: the terminal cost's) */
    const double* mult_hi;
    double rho;             /* their penalty (> 0) */
    const double* P_seq;    /* (N, nx, nx) stage weights (symmetric) */
    const double* R;        /* (nu, nu) column-major */
    const double* P_N;      /* (nx, nx) column-major */
    /* AL = [x_min, x_max, mult_lo, mult_hi, rho] (one knot's multipliers) */
    ddp_fn knot;            /* knot [x,u,p,dt,x_ref,P,R,u_ref,AL] or knot_sq [+u_min,u_max] -> [x_next,F_x,F_u,l,l_x,l_u,l_xx,l_uu,l_ux] */
    ddp_fn fwd;             /* fwd_step [x,xbar,ubar,k,K,alpha,p,dt,x_ref,P,R,u_ref,AL,u_min,u_max] -> [x_next,u,l] (_sq: [x_next,v,u,l]) */
    ddp_fn hess;            /* knot_hess [x,u,p,dt,lam] or knot_hess_sq [+u_min,u_max] -> [H_xx,H_uu,H_ux]; fn NULL for iLQR */
    ddp_fn term;            /* terminal [x,x_ref,P_N,AL] -> [l_f,l_f_x,l_f_xx] */
    /* options (SolverOptions) */
    int max_iterations;
    double mu_init;         /* the mu this solve starts from */
    double mu_factor_init;  /* the carried-over factor (1 for a fresh solve) */
    double mu_factor;       /* SolverOptions.mu_factor */
    double mu_min;
    double mu_max;
    double alpha_min;
    int line_search;        /* enum ddp_line_search */
    double accept_ratio;
    double cost_rtol;
    double feedforward_tol;
    int stop_on_line_search_failure;
    double time_budget_s;   /* < 0: none */
    int final_gains;
    /* per call: inputs */
    const double* x0;       /* (nx) */
    const double* U_init;   /* (N, nu) (V in squash mode) */
    /* the rollout of U_init from x0, already computed (an MPC's warm start): NULL: the solve rolls
       U_init out itself; else its states (N+1, nx), applied controls (N, nu) and cost J_init, which
       the solve takes as its initial trajectory instead (the same numbers bit for bit) */
    const double* X_init;
    const double* U_applied_init;
    double J_init;
    /* outputs (arrays of the caller) */
    double* X;              /* (N+1, nx) */
    double* U;              /* (N, nu) applied controls */
    double* V;              /* (N, nu) squash mode (else untouched) */
    double* k;              /* (N, nu) gains of the last accepted backward sweep */
    double* K;              /* (N, nu, nx) */
    double cost;
    double initial_cost;
    int iterations;
    int n_history;          /* history entries written (<= iterations: a time-budget stop writes none) */
    int stop;               /* enum ddp_stop */
    double mu;
    double mu_factor_out;
    double total_s;
    double backward_s;
    double forward_s;
    /* history, one entry per iteration (arrays of max_iterations entries) */
    double* h_cost;
    double* h_mu;
    double* h_alpha;
    double* h_expected;
    double* h_actual;
    int* h_accepted;
    int* h_failures;
    int* h_clamped;
    double* h_backward_s;
    double* h_forward_s;
    /* failure (return value != 0): the sweep's failure record of the aborting call */
    ddp_sweep_args fail;
    char message[256];
    /* the model's own inequalities (codegen.spec path_g / terminal_h), the last inputs of knot /
       knot_sq / fwd_step (mult_g, g_on) and of terminal (mult_h, h_on, then p) */
    int ng;
    int nh;
    const double* mult_g;   /* (N, ng) the path inequalities' multipliers per knot */
    const double* g_on;     /* (ng) their switches in {0, 1} */
    const double* mult_h;   /* (nh) the terminal inequalities' multipliers */
    const double* h_on;     /* (nh) their switches */
} ddp_solve_args;

void* ddp_solver_create(int nu, double eps_abs, int max_iter, char* err, int errlen);
void ddp_solver_destroy(void* handle);
int ddp_solve(void* handle, ddp_solve_args* s);
/* one rollout (forward sweep, eq. 2.20 + 3.1 / 3.2) with the problem of s: X (N+1,nx), U, V (N,nu), J */
int ddp_rollout(void* handle, ddp_solve_args* s, const double* x0, const double* Xbar, const double* Ubar,
                const double* k, const double* K, double alpha, double* X, double* U, double* V, double* J);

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
