/* The compiled hot paths of the robot's model: the plant's RK4 step (robot.py, RobotPlant.step) and the
 * sliding surface (surface.py, sliding_surface).  robot_kernel.py loads it; the Python code is the
 * reference and the fallback where no C compiler is found.
 *
 * The results are bit-identical to the Python code's, on every CPU: each line is the Python line it
 * mirrors, with its operations in Python's order (C and Python both group a - b - c as (a - b) - c and
 * bind unary minus first); the build has no fused multiply-add (-ffp-contract=off), no fast-math, and no
 * sincos in place of a sin and a cos (-fno-builtin-sin -fno-builtin-cos: glibc's sincos is its own code).
 * sin, cos, tanh, atan2 and fmod are the C library's, which Python's math module calls for finite
 * arguments; sqrt is IEEE's.  math.hypot is CPython's own algorithm, so Python computes it and passes it
 * in.  Where Python would raise (a division by zero, the fmod or cos of an infinite angle) or where an input
 * or a result is not finite, each function returns 1 and writes nothing: robot_kernel.py then runs the
 * Python code, which raises, or returns, exactly what it always did (a NaN's sign bit included, which
 * depends on the order of an operation's operands).  robot_kernel.py calls them with Python floats only. */
#include <math.h>

/* Bumped whenever a struct or a function's meaning changes: robot_kernel.py refuses a library of another
 * version (a stale cache entry, a foreign build) and runs the Python code. */
#define ROBOT_KERNEL_VERSION 1

/* One plant: constants set once (robot.py's precomputed ones, and the disturbance's), then per step the
 * io block: state (x, y, theta, v, w) in and out, then t, dt, tau_l, tau_r (saturated here), n_sub. */
typedef struct {
    double inv_rm, R_over_rI, md_over_I, d, b_over_r, R, tau_max;
    double constant[2], amplitude[2], omega[2], phase[2];   /* the disturbance, (left, right) */
    double io[10];
} robot_plant_t;

/* One sliding surface: its parameters, then in = (x, y, theta, v, w, x_r, y_r, theta_r, v_r, w_r,
 * vdot_r, wdot_r, hypot(x, y), hypot(x_r, y_r)) and out = SurfaceTerms' ten fields in their order. */
typedef struct {
    double k0, k1, k2, k3, eps_e, eps_t, rho_min;
    double in[14];
    double out[10];
} robot_surface_t;

int robot_kernel_version(void) { return ROBOT_KERNEL_VERSION; }
int robot_plant_size(void) { return (int)sizeof(robot_plant_t); }
int robot_surface_size(void) { return (int)sizeof(robot_surface_t); }

/* RobotPlant.derivative, with Disturbance.evaluate inlined. */
static void derivative(const robot_plant_t *p, double t, const double s[5], double tau_l, double tau_r,
                       double k[5])
{
    double theta = s[2], v = s[3], w = s[4];
    double d_l = p->constant[0] + p->amplitude[0] * cos(p->omega[0] * t + p->phase[0]);
    double d_r = p->constant[1] + p->amplitude[1] * cos(p->omega[1] * t + p->phase[1]);
    double b_r = p->b_over_r;
    double net_l = tau_l - d_l - b_r * (v - p->R * w);
    double net_r = tau_r - d_r - b_r * (v + p->R * w);
    k[0] = v * cos(theta);
    k[1] = v * sin(theta);
    k[2] = w;
    k[3] = p->d * w * w + (net_l + net_r) * p->inv_rm;
    k[4] = (net_r - net_l) * p->R_over_rI - p->md_over_I * v * w;
}

/* Python's min(max(tau, -lim), lim): NaN passes through. */
static double saturated(double tau, double lim)
{
    double out = tau;
    if (-lim > out) out = -lim;
    if (lim < out) out = lim;
    return out;
}

/* RobotPlant.step from io: n_sub RK4 sub-steps of dt from t; the state is written back into io.  Returns 1,
 * and writes nothing, where the state is not finite (Python may have raised on the way: math.cos of an
 * infinite angle), else 0. */
int robot_plant_step(robot_plant_t *p)
{
    double *io = p->io;
    double s[5], k1[5], k2[5], k3[5], k4[5], stage[5];
    double t = io[5], dt = io[6], n_sub = io[9];
    double tau_l = saturated(io[7], p->tau_max), tau_r = saturated(io[8], p->tau_max);
    int j;
    for (j = 0; j < 5; j++) s[j] = io[j];
    for (double i = 0.0; i < n_sub; i += 1.0) {
        double ts = t + i * dt;
        derivative(p, ts, s, tau_l, tau_r, k1);
        for (j = 0; j < 5; j++) stage[j] = s[j] + 0.5 * dt * k1[j];
        derivative(p, ts + 0.5 * dt, stage, tau_l, tau_r, k2);
        for (j = 0; j < 5; j++) stage[j] = s[j] + 0.5 * dt * k2[j];
        derivative(p, ts + 0.5 * dt, stage, tau_l, tau_r, k3);
        for (j = 0; j < 5; j++) stage[j] = s[j] + dt * k3[j];
        derivative(p, ts + dt, stage, tau_l, tau_r, k4);
        for (j = 0; j < 5; j++) s[j] = s[j] + dt / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j]);
    }
    for (j = 0; j < 5; j++)
        if (!isfinite(s[j])) return 1;
    for (j = 0; j < 5; j++) io[j] = s[j];
    return 0;
}

/* a / b, noting where Python would raise ZeroDivisionError. */
static double quotient(double a, double b, int *python)
{
    if (b == 0.0) {
        *python = 1;
        return 0.0;
    }
    return a / b;
}
#define DIV(a, b) quotient((a), (b), python)

/* polar.py's wrap_angle, to (-pi, pi]; Python's math.fmod raises for an infinite angle. */
static double wrap_angle(double angle, int *python)
{
    const double pi = 3.14159265358979323846, two_pi = 2.0 * pi;
    if (-pi < angle && angle <= pi) return angle;
    if (!isfinite(angle)) {
        *python = 1;
        return 0.0;
    }
    double wrapped = fmod(angle + pi, two_pi);
    if (wrapped <= 0.0) wrapped += two_pi;
    return wrapped - pi;
}

static double sign(double x) { return x > 0.0 ? 1.0 : x < 0.0 ? -1.0 : 0.0; }

/* sliding_surface; 1 where the Python code must run instead (see the top of this file), else 0. */
int robot_surface(robot_surface_t *p)
{
    int flag = 0, *python = &flag, j;
    const double *in = p->in;
    for (j = 0; j < 14; j++)
        if (!isfinite(in[j])) return 1;
    double x = in[0], y = in[1], theta = in[2], v = in[3], w = in[4];
    double x_r = in[5], y_r = in[6], theta_r = in[7], v_r = in[8], w_r = in[9], vdot_r = in[10], wdot_r = in[11];
    double k0 = p->k0, k1 = p->k1, k2 = p->k2, k3 = p->k3;
    /* Robot in polar coordinates, rho clamped so that nothing divides by zero. */
    double rho = in[12];
    int rho_clamped = rho < p->rho_min;
    if (rho_clamped) rho = p->rho_min;
    double phi = atan2(y, x);
    double a = phi - theta;
    double sa = sin(a), ca = cos(a);
    double rhod = rho_clamped ? 0.0 : v * ca;
    double phid = DIV(-v * sa, rho);
    /* Reference in polar coordinates. */
    double rho_r = p->rho_min > in[13] ? p->rho_min : in[13];
    double phi_r = atan2(y_r, x_r);
    double a_r = phi_r - theta_r;
    double sa_r = sin(a_r), ca_r = cos(a_r);
    double rhod_r = v_r * ca_r;
    double phid_r = DIV(-v_r * sa_r, rho_r);
    /* Errors and their rates. */
    double e_rho = rho - rho_r;
    double e_phi = wrap_angle(phi - phi_r, python);
    double e_th = wrap_angle(theta - theta_r, python);
    double ed_rho = rhod - rhod_r, ed_phi = phid - phid_r, ed_th = w - w_r;
    double s_rho = ed_rho + k1 * e_rho, s_phi = ed_phi + k2 * e_phi, s_th = ed_th + k3 * e_th;
    /* Smoothed switching functions (smooth_sign, smooth_abs). */
    double sg_rho, dsg_rho, sg_phi, dsg_phi, ab_th, dab_th;
    if (p->eps_e > 0.0) {
        sg_rho = tanh(e_rho / p->eps_e);
        dsg_rho = (1.0 - sg_rho * sg_rho) / p->eps_e;
        sg_phi = tanh(e_phi / p->eps_e);
        dsg_phi = (1.0 - sg_phi * sg_phi) / p->eps_e;
    } else {
        sg_rho = sign(e_rho), dsg_rho = 0.0;
        sg_phi = sign(e_phi), dsg_phi = 0.0;
    }
    if (p->eps_t > 0.0) {
        double root = sqrt(s_th * s_th + p->eps_t * p->eps_t);
        ab_th = root - p->eps_t;
        dab_th = DIV(s_th, root);
    } else {
        ab_th = fabs(s_th), dab_th = sign(s_th);
    }
    double b1 = sg_rho, b2 = DIV(sg_phi, rho);
    double sig1 = s_rho + k0 * ab_th * b1;
    double sig2 = s_phi + k0 * ab_th * b2;
    double sig3 = s_th;
    /* S = M(q_c) sig and beta = M(q_c) b. */
    double rsa = rho * sa, rca = rho * ca;
    double S1 = ca * sig1 - rsa * sig2;
    double S2 = sa * sig1 + rca * sig2 + sig3;
    double beta1 = ca * b1 - rsa * b2;
    double beta2 = sa * b1 + rca * b2;
    double gain = k0 * dab_th;
    double A12 = gain * beta1;
    double A22 = 1.0 + gain * beta2;
    /* Phi0 = Mdot sig + M inner + k0 sgn'(s_th)(k3 thd_e - wdot_r) beta + k0 |s_th| M bdot */
    double ad = phid - w;
    double Md11 = -sa * ad, Md12 = -rhod * sa - rca * ad;
    double Md21 = ca * ad, Md22 = rhod * ca - rsa * ad;
    double vv = v * v;
    double c_rho = DIV(vv, rho) * sa * sa + v * w * sa;
    double c_phi = DIV(2.0 * vv, rho * rho) * sa * ca + DIV(v * w * ca, rho);
    double vvr = v_r * v_r;
    double cr_rho = DIV(vvr, rho_r) * sa_r * sa_r + v_r * w_r * sa_r;
    double cr_phi = DIV(2.0 * vvr, rho_r * rho_r) * sa_r * ca_r + DIV(v_r * w_r * ca_r, rho_r);
    double in1 = c_rho - vdot_r * ca_r - cr_rho + k1 * ed_rho;
    double in2 = c_phi + DIV(vdot_r * sa_r, rho_r) - cr_phi + k2 * ed_phi;
    double in3 = -wdot_r + k3 * ed_th;
    double bd1 = dsg_rho * ed_rho;
    double bd2 = DIV(dsg_phi * ed_phi, rho) - DIV(sg_phi * rhod, rho * rho);
    double coupling = gain * (k3 * ed_th - wdot_r);
    double kab = k0 * ab_th;
    double Phi0_1 = (Md11 * sig1 + Md12 * sig2
                     + ca * in1 - rsa * in2
                     + coupling * beta1
                     + kab * (ca * bd1 - rsa * bd2));
    double Phi0_2 = (Md21 * sig1 + Md22 * sig2
                     + sa * in1 + rca * in2 + in3
                     + coupling * beta2
                     + kab * (sa * bd1 + rca * bd2));
    /* A NaN's sign depends on which operand of an operation was the NaN, and C orders operands as it likes:
     * any result that is not finite comes from the Python code. */
    if (flag || !isfinite(S1) || !isfinite(S2) || !isfinite(A12) || !isfinite(A22) || !isfinite(Phi0_1)
        || !isfinite(Phi0_2) || !isfinite(e_rho) || !isfinite(e_phi) || !isfinite(e_th) || !isfinite(s_th))
        return 1;
    double *out = p->out;
    out[0] = S1, out[1] = S2, out[2] = A12, out[3] = A22, out[4] = Phi0_1, out[5] = Phi0_2;
    out[6] = e_rho, out[7] = e_phi, out[8] = e_th, out[9] = s_th;
    return 0;
}
