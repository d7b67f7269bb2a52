/* An experiment, not part of the product: the WNN step of fmus/model/wnn.py (evaluate, and adapt by the
 * "sigma" law) as one C function each, to measure what a compiled kernel would give (issue 16's ASMC
 * target).  benchmarks/bench_wnn_kernel.py compiles it, runs the paper's experiment with it in place of
 * the numpy code, and compares every recorded signal with the numpy run.
 *
 * The element-wise operations are numpy's, in numpy's order (compiled with -ffp-contract=off: no fused
 * multiply-add).  Two things differ: exp is the C library's, where numpy uses its own SIMD exp on CPUs
 * with AVX-512; and W . Phi is summed left to right, where numpy calls BLAS.
 *
 * Layouts as in wnn.py: theta[k] = (W_k [N], m_k [4][N], d_k [4][N]); z, z2, gauss, psi [2][4][N];
 * phi [2][N]. */
#include <math.h>
#define NI 4
/* buffers: z, z2, gauss, psi: [2][NI][N]; phi [2][N]; theta [2][N + 2*NI*N] */
void wnn_evaluate(const double *x4, const double *inv_scale, const double *theta, int N,
                  double *z, double *z2, double *gauss, double *psi, double *phi, double *g) {
    int P = N + 2 * NI * N;
    double x[NI];
    for (int i = 0; i < NI; i++) x[i] = x4[i] * inv_scale[i];
    for (int k = 0; k < 2; k++) {
        const double *W = theta + k * P, *m = W + N, *d = m + NI * N;
        double acc = 0.0;
        for (int j = 0; j < N; j++) {
            double p = 1.0;
            for (int i = 0; i < NI; i++) {
                int a = (k * NI + i) * N + j, b = i * N + j;
                double zz = (x[i] - m[b]) / d[b];
                double q = zz * zz;
                double gs = exp(q * -0.5);
                double ps = (1.0 - q) * gs;
                z[a] = zz; z2[a] = q; gauss[a] = gs; psi[a] = ps;
                p = i == 0 ? ps : p * ps;
            }
            phi[k * N + j] = p;
            acc += W[j] * p;
        }
        g[k] = acc;
    }
}

int wnn_adapt_sigma(double *theta, const double *theta0, int N, const double *z, const double *z2,
                    const double *gauss, const double *psi, const double *phi, const double *h_lam,
                    const double *e, const double *decay, const double *pullc, double dmin, double *grad) {
    int P = N + 2 * NI * N;
    double total = 0.0;
    for (int k = 0; k < 2; k++) {
        double lam_e = h_lam[k] * e[k], neg = -lam_e;
        double *W = theta + k * P, *gw = grad + k * P, *gm = gw + N, *gd = gm + NI * N;
        const double *d = W + N + NI * N;
        for (int j = 0; j < N; j++) {
            double lw = neg * W[j];
            gw[j] = phi[k * N + j] * lam_e;
            double pre[NI], suf[NI];
            const double *ps = psi + k * NI * N + j;
            pre[0] = 1.0; for (int i = 1; i < NI; i++) pre[i] = i == 1 ? ps[0] : pre[i - 1] * ps[(i - 1) * N];
            suf[NI - 1] = 1.0; for (int i = NI - 2; i >= 0; i--) suf[i] = i == NI - 2 ? ps[(NI - 1) * N] : suf[i + 1] * ps[(i + 1) * N];
            for (int i = 0; i < NI; i++) {
                int a = (k * NI + i) * N + j, b = i * N + j;
                double s = (z2[a] - 3.0) * z[a];
                s = s * gauss[a]; s = s * pre[i]; s = s * suf[i]; s = s / d[b];
                gm[b] = s * lw;
                gd[b] = gm[b] * z[a];
            }
        }
        for (int t = 0; t < P; t++) total += grad[k * P + t];
    }
    if (!isfinite(total)) return 0;
    for (int k = 0; k < 2; k++) {
        double *th = theta + k * P; const double *t0 = theta0 + k * P, *gr = grad + k * P;
        for (int t = 0; t < P; t++) { double v = th[t] * decay[k]; v = v + gr[t]; v = v + pullc[k] * t0[t]; th[t] = v; }
        double *d = th + N + NI * N;
        for (int t = 0; t < NI * N; t++) if (d[t] < dmin) d[t] = dmin;
    }
    return 1;
}
