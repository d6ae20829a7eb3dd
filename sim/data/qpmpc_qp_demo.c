/*
 * qpmpc_qp_demo: solves the QPs recorded from a Python flight with the OSQP code generated for
 * the controller's fixed-pattern QP, and compares its solutions with the Python ones.
 *
 * Written by `qpmpc export-c` (sim/export_c.py); see docs/export-c.md. Build with ./build.sh,
 * run as ./qpmpc_qp_demo [DATA] (default: qp_data.bin beside the program). The data file (little-endian, written by the export):
 *
 *   header   char magic[8] = "QPMPCQP1"; int32 n, m, nnzP, nnzA, count, flight_max_iter,
 *            tight_max_iter, reserved; double rho, flight_eps_abs, flight_eps_rel, tight_eps_abs,
 *            tight_eps_rel
 *   pattern  int32 P_p[n+1], P_i[nnzP], A_p[n+1], A_i[nnzA]   (CSC, P upper triangular)
 *   count x  double t; int32 has_warm, has_flight_ref;
 *            double Px[nnzP], q[n], Ax[nnzA], l[m], u[m], x_warm[n], y_warm[m],
 *                   z_flight[n], z_tight[n]
 *
 * Two passes over the recorded QPs, each one exactly what the Python side did: for each QP,
 * update q, l, u, then P and A (values only: the pattern is fixed); warm start when the controller did;
 * solve. Pass 1 runs the settings the code was generated with (the controller's own) and compares
 * with the controller's in-flight answers z_flight; pass 2 resets rho, tightens eps_abs/eps_rel and
 * compares with z_tight, the Python OSQP re-solve at those settings. The relative difference of a
 * QP is max|z_C - z_Py| / max(max|z_Py|, 1e-9); the last line printed is pass 2's largest,
 * `max_rel_diff=<float>`. Exit status 0 when every QP was solved, 1 otherwise, 2 for a bad file.
 */

#define _POSIX_C_SOURCE 200809L

#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "osqp.h"
#include "workspace.h"
/* private OSQP headers, shipped with the generated code: only to check the pattern */
#include "algebra_impl.h"
#include "types.h"

typedef struct {
  double t;
  int32_t has_warm, has_flight_ref;
  double *Px, *q, *Ax, *l, *u, *xw, *yw, *z_flight, *z_tight;
} Record;

static FILE *fin;
static const char *fname;

static void die(const char *what) {
  fprintf(stderr, "error: %s: %s\n", fname, what);
  exit(2);
}

static void read_exact(void *dst, size_t size, size_t count) {
  if (fread(dst, size, count, fin) != count) die("truncated or unreadable data file");
}

static int32_t read_i32(void) {
  int32_t v;
  read_exact(&v, sizeof v, 1);
  return v;
}

static double read_f64(void) {
  double v;
  read_exact(&v, sizeof v, 1);
  return v;
}

static double *read_vec(int32_t len) {
  double *v = malloc(sizeof(double) * (size_t)(len > 0 ? len : 1));
  if (!v) die("out of memory");
  read_exact(v, sizeof(double), (size_t)len);
  return v;
}

static int pattern_matches(const OSQPCscMatrix *M, const int32_t *p, const int32_t *i, int32_t ncol, int32_t nnz) {
  if (M->n != ncol || M->p[ncol] != nnz) return 0;
  for (int32_t k = 0; k <= ncol; ++k)
    if (M->p[k] != p[k]) return 0;
  for (int32_t k = 0; k < nnz; ++k)
    if (M->i[k] != i[k]) return 0;
  return 1;
}

static double now_us(void) {
  struct timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return 1e6 * (double)ts.tv_sec + 1e-3 * (double)ts.tv_nsec;
}

static int cmp_double(const void *a, const void *b) {
  double x = *(const double *)a, y = *(const double *)b;
  return (x > y) - (x < y);
}

static double median(double *v, int32_t n) {
  qsort(v, (size_t)n, sizeof(double), cmp_double);
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

/* one pass: returns the largest relative difference (or -1 when no QP had a reference) */
static double run_pass(const char *label, Record *rec, int32_t count, int32_t n, int32_t m, int32_t nnzP,
                       int32_t nnzA, int use_flight_ref, int *failures) {
  double worst = -1.0;
  double *times = malloc(sizeof(double) * (size_t)count), *iters = malloc(sizeof(double) * (size_t)count);
  if (!times || !iters) die("out of memory");
  for (int32_t k = 0; k < count; ++k) {
    Record *r = &rec[k];
    double t0 = now_us();
    /* vectors first, then matrices: the order of the controller's backend (and of OSQP.update) */
    OSQPInt flag = osqp_update_data_vec(&solver, r->q, r->l, r->u);
    if (!flag) flag = osqp_update_data_mat(&solver, r->Px, OSQP_NULL, nnzP, r->Ax, OSQP_NULL, nnzA);
    if (!flag && r->has_warm) flag = osqp_warm_start(&solver, r->xw, r->yw);
    if (!flag) flag = osqp_solve(&solver);
    times[k] = now_us() - t0;
    iters[k] = (double)solver.info->iter;
    if (flag || solver.info->status_val != OSQP_SOLVED) {
      ++*failures;
      fprintf(stderr, "%s: QP %d (t = %.3f s): exit flag %d, status %s\n", label, (int)k, r->t, (int)flag,
              solver.info->status);
      continue;
    }
    const double *ref = use_flight_ref ? r->z_flight : r->z_tight;
    if (use_flight_ref && !r->has_flight_ref) continue;
    double dmax = 0.0, zmax = 0.0;
    for (int32_t j = 0; j < n; ++j) {
      double d = fabs(solver.solution->x[j] - ref[j]);
      if (d > dmax) dmax = d;
      if (fabs(ref[j]) > zmax) zmax = fabs(ref[j]);
    }
    double rel = dmax / (zmax > 1e-9 ? zmax : 1e-9);
    if (rel > worst) worst = rel;
  }
  (void)m;
  printf("%s: eps_abs %g, eps_rel %g, max_iter %d: iterations median %g, solve (update + solve) median %.1f us, "
         "largest relative difference %.3g\n",
         label, solver.settings->eps_abs, solver.settings->eps_rel, (int)solver.settings->max_iter,
         median(iters, count), median(times, count), worst);
  free(times);
  free(iters);
  return worst;
}

int main(int argc, char **argv) {
  /* default: qp_data.bin beside the program */
  static char beside[4096];
  const char *slash = strrchr(argv[0], '/');
  int dir_len = slash ? (int)(slash - argv[0]) + 1 : 0;
  snprintf(beside, sizeof beside, "%.*sqp_data.bin", dir_len, argv[0]);
  fname = argc > 1 ? argv[1] : beside;
  fin = fopen(fname, "rb");
  if (!fin) die("cannot open the data file");
  char magic[8];
  read_exact(magic, 1, 8);
  if (memcmp(magic, "QPMPCQP1", 8) != 0) die("not a qpmpc QP data file (bad magic)");
  int32_t n = read_i32(), m = read_i32(), nnzP = read_i32(), nnzA = read_i32(), count = read_i32();
  int32_t flight_max_iter = read_i32(), tight_max_iter = read_i32();
  (void)read_i32();
  double rho = read_f64(), flight_eps_abs = read_f64(), flight_eps_rel = read_f64();
  double tight_eps_abs = read_f64(), tight_eps_rel = read_f64();
  if (n <= 0 || m <= 0 || nnzP <= 0 || nnzA <= 0 || count <= 0) die("bad dimensions in the header");

  OSQPInt n_ws, m_ws;
  osqp_get_dimensions(&solver, &m_ws, &n_ws);
  if (n_ws != n || m_ws != m) die("dimensions differ from the generated workspace");
  int32_t *Pp = malloc(sizeof(int32_t) * (size_t)(n + 1)), *Pi = malloc(sizeof(int32_t) * (size_t)nnzP);
  int32_t *Ap = malloc(sizeof(int32_t) * (size_t)(n + 1)), *Ai = malloc(sizeof(int32_t) * (size_t)nnzA);
  if (!Pp || !Pi || !Ap || !Ai) die("out of memory");
  read_exact(Pp, sizeof(int32_t), (size_t)(n + 1));
  read_exact(Pi, sizeof(int32_t), (size_t)nnzP);
  read_exact(Ap, sizeof(int32_t), (size_t)(n + 1));
  read_exact(Ai, sizeof(int32_t), (size_t)nnzA);
  if (!pattern_matches(solver.work->data->P->csc, Pp, Pi, n, nnzP) ||
      !pattern_matches(solver.work->data->A->csc, Ap, Ai, n, nnzA))
    die("the recorded sparsity pattern differs from the generated workspace's");

  Record *rec = calloc((size_t)count, sizeof(Record));
  if (!rec) die("out of memory");
  for (int32_t k = 0; k < count; ++k) {
    Record *r = &rec[k];
    r->t = read_f64();
    r->has_warm = read_i32();
    r->has_flight_ref = read_i32();
    r->Px = read_vec(nnzP);
    r->q = read_vec(n);
    r->Ax = read_vec(nnzA);
    r->l = read_vec(m);
    r->u = read_vec(m);
    r->xw = read_vec(n);
    r->yw = read_vec(m);
    r->z_flight = read_vec(n);
    r->z_tight = read_vec(n);
  }
  if (fgetc(fin) != EOF) die("trailing bytes after the last record");
  fclose(fin);
  printf("qpmpc_qp_demo: %d QPs, n = %d, m = %d, nnz(P) = %d, nnz(A) = %d; pattern matches the generated "
         "workspace (OSQP %s)\n", (int)count, (int)n, (int)m, (int)nnzP, (int)nnzA, osqp_version());

  int failures = 0;
  OSQPSettings s = *solver.settings;
  if (s.max_iter != flight_max_iter || s.eps_abs != flight_eps_abs || s.eps_rel != flight_eps_rel)
    die("the generated workspace's settings differ from the flight settings in the data file");
  run_pass("pass 1, flight settings vs the controller's answers", rec, count, n, m, nnzP, nnzA, 1, &failures);

  /* pass 2: the same sequence at tight tolerances, from the initial rho (as the Python side) */
  s.eps_abs = tight_eps_abs;
  s.eps_rel = tight_eps_rel;
  s.max_iter = tight_max_iter;
  if (osqp_update_settings(&solver, &s) || osqp_update_rho(&solver, rho)) die("OSQP refused the tight settings");
  double worst = run_pass("pass 2, tight settings vs the Python re-solve", rec, count, n, m, nnzP, nnzA, 0, &failures);
  if (failures) printf("%d QP solves failed\n", failures);
  printf("max_rel_diff=%.6e\n", worst < 0 ? NAN : worst);
  return failures ? 1 : 0;
}
