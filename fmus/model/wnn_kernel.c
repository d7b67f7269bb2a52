/* The compiled step of the wavelet networks of wnn.py, for both channels and every node: the forward pass
 * in two parts (wnn_prepare, then numpy's exp, then wnn_activate) and one Euler step of the adaptation
 * law (wnn_adapt).  wnn_kernel.py loads it and wnn.py calls it; the numpy code in wnn.py is the
 * reference and the fallback where no C compiler is found.
 *
 * The results are bit-identical to the numpy code's, on every CPU: every operation here is an IEEE
 * addition, subtraction, multiplication, division or comparison, done in numpy's order (compiled with
 * -ffp-contract=off, so no fused multiply-add, and without -ffast-math).  What numpy computes with its
 * own routines, which differ between CPUs, stays in numpy: the exponential (its SIMD exp on AVX-512),
 * the dot products W . Phi and the weight norm of the projection (BLAS).
 *
 * Layouts, as in wnn.py, C order: theta[k] = (W_k [N], m_k [4][N], d_k [4][N]) for k = 0, 1, so P = 9 N
 * numbers per channel; z, z2, gauss, psi are [2][4][N]; phi is [2][N]; grad is laid out as theta. */
#include <math.h>

/* Bumped whenever the struct or a function's meaning changes: wnn_kernel.py refuses a library of
 * another version (a stale cache entry, a foreign build) and uses numpy. */
#define WNN_KERNEL_VERSION 2
#define NI 4                        /* inputs per network */

enum { LAW_LEAKAGE = 0, LAW_PROJECTION = 1 };

/* Everything one network's step reads and writes.  The pointers are set once, to the network's own numpy
 * buffers; the scalars are written by Python before each call. */
typedef struct {
    int nodes;                      /* N */
    int law;                        /* LAW_LEAKAGE (sigma, e-modification) or LAW_PROJECTION */
    double x[NI];                   /* raw inputs (S1, S2, v, w), written before wnn_prepare */
    double h_lambda_e[2];           /* h lambda_k e_k, written before wnn_adapt */
    double decay[2];                /* leakage: theta_k <- decay_k theta_k + grad_k + pull_k theta0_k */
    double pull[2];
    double dilation_min, dilation_max, translation_max;  /* bounds (the maxima: projection only) */
    const double *inv_scale;        /* [NI] */
    double *theta;                  /* [2][P] */
    const double *theta0;           /* [2][P] */
    double *z, *z2, *gauss, *psi;   /* [2][NI][N] */
    double *phi;                    /* [2][N] */
    double *grad;                   /* [2][P] */
} wnn_step;

int wnn_kernel_version(void) { return WNN_KERNEL_VERSION; }

/* Size of the struct as this compiler lays it out: wnn_kernel.py checks it against its ctypes mirror. */
int wnn_step_size(void) { return (int)sizeof(wnn_step); }

/* z = (x - m) / d, z^2 and -z^2 / 2 (into gauss, which numpy's exp then turns into exp(-z^2 / 2)). */
void wnn_prepare(wnn_step *s) {
    const int N = s->nodes, P = N + 2 * NI * N;
    double x[NI];
    for (int i = 0; i < NI; i++) x[i] = s->x[i] * s->inv_scale[i];
    for (int k = 0; k < 2; k++) {
        const double *m = s->theta + k * P + N, *d = m + NI * N;
        for (int i = 0; i < NI; i++) {
            for (int j = 0; j < N; j++) {
                const int a = (k * NI + i) * N + j, b = i * N + j;
                const double zz = (x[i] - m[b]) / d[b];
                const double q = zz * zz;
                s->z[a] = zz; s->z2[a] = q; s->gauss[a] = q * -0.5;
            }
        }
    }
}

/* psi = (1 - z^2) exp(-z^2 / 2) and Phi_j = prod_i psi_ij, the product taken in the order of i. */
void wnn_activate(wnn_step *s) {
    const int N = s->nodes;
    for (int k = 0; k < 2; k++) {
        for (int j = 0; j < N; j++) {
            double product = 0.0;
            for (int i = 0; i < NI; i++) {
                const int a = (k * NI + i) * N + j;
                const double ps = (1.0 - s->z2[a]) * s->gauss[a];
                s->psi[a] = ps;
                product = i == 0 ? ps : product * ps;
            }
            s->phi[k * N + j] = product;
        }
    }
}

static double clip(double v, double low, double high) { return v < low ? low : (v > high ? high : v); }

/* The gradient term h lambda_k e_k grad_k first, from the pass in the buffers; returns 0 and changes
 * nothing when an element of it is not finite, else applies the law (the projection without its ball,
 * which wnn.py applies) and returns 1. */
int wnn_adapt(wnn_step *s) {
    const int N = s->nodes, P = N + 2 * NI * N;
    int finite = 1;
    for (int k = 0; k < 2; k++) {
        const double lam_e = s->h_lambda_e[k], neg = -lam_e;
        const double *W = s->theta + k * P, *d = W + N + NI * N;
        double *gw = s->grad + k * P, *gm = gw + N, *gd = gm + NI * N;
        for (int j = 0; j < N; j++) {
            const double lam_w = neg * W[j];
            const double *ps = s->psi + k * NI * N + j;  /* ps[i * N]: psi of input i at node j */
            /* Products of psi over the inputs before and after i (numpy's cumulative products: 1 * psi is
             * exactly psi), so that no psi, which can be 0, is divided out */
            double before[NI], after[NI];
            before[0] = 1.0;
            for (int i = 1; i < NI; i++) before[i] = before[i - 1] * ps[(i - 1) * N];
            after[NI - 1] = 1.0;
            for (int i = NI - 2; i >= 0; i--) after[i] = after[i + 1] * ps[(i + 1) * N];
            gw[j] = s->phi[k * N + j] * lam_e;
            for (int i = 0; i < NI; i++) {
                const int a = (k * NI + i) * N + j, b = i * N + j;
                double slope = (s->z2[a] - 3.0) * s->z[a];   /* psi'(z) = z (z^2 - 3) exp(-z^2/2) ... */
                slope = slope * s->gauss[a];
                slope = slope * before[i];
                slope = slope * after[i];
                slope = slope / d[b];                          /* ... times the other inputs' psi, / d */
                gm[b] = slope * lam_w;
                gd[b] = gm[b] * s->z[a];
            }
        }
        for (int t = 0; t < P; t++) finite = finite && isfinite(gw[t]);
    }
    if (!finite) return 0;
    for (int k = 0; k < 2; k++) {
        double *theta = s->theta + k * P;
        const double *theta0 = s->theta0 + k * P, *grad = s->grad + k * P;
        double *m = theta + N, *d = m + NI * N;
        if (s->law == LAW_LEAKAGE) {
            for (int t = 0; t < P; t++) {
                double v = theta[t] * s->decay[k];
                v = v + grad[t];
                theta[t] = v + s->pull[k] * theta0[t];
            }
            for (int t = 0; t < NI * N; t++) if (d[t] < s->dilation_min) d[t] = s->dilation_min;
        } else {
            for (int t = 0; t < P; t++) theta[t] += grad[t];
            for (int t = 0; t < NI * N; t++) m[t] = clip(m[t], -s->translation_max, s->translation_max);
            for (int t = 0; t < NI * N; t++) d[t] = clip(d[t], s->dilation_min, s->dilation_max);
            /* the ball |W_k| <= weight_max: in numpy (its norm is a BLAS dot product) */
        }
    }
    return 1;
}
