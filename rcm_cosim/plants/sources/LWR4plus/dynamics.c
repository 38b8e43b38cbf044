/* Rigid-body kinematics and dynamics of the KUKA LWR4+ (standard DH, 7 revolute joints).
 *
 * Conventions. Link i (1..7) carries DH frame i; T_{i-1,i} = Rz(theta) Tz(d) Tx(a) Rx(alpha) with
 * theta = q_i + theta_offset_i, so R_i = Rz(theta) Rx(alpha). Joint i turns link i about z_{i-1}.
 * Every per-link quantity below is expressed in link i's own frame, referred to origin i. In that
 * frame two things are constant (independent of q), which keeps the recursions cheap:
 *   z_i = R_i^T e_z = (0, sin alpha, cos alpha)          joint i axis,
 *   r_i = R_i^T (a cos theta, a sin theta, d) = (a, d sin alpha, d cos alpha)
 *                                                        origin i-1 -> origin i.
 * The joint's motion subspace at origin i is S_i = (z_i, z_i x r_i) (angular; linear).
 * Spatial vectors are (angular; linear). The geometry comes from the generated lwr4plus_params.h, the
 * links' inertial parameters from an LwrLinks set (the nominal table's for the functions without one).
 * No global mutable state: every function works on its arguments and its own stack.
 */
#include "dynamics.h"

#include <math.h>
#include <stddef.h>

#include "lwr4plus_params.h"

typedef struct {
    double x, y, z;
} vec3;

/* Symmetric 3x3 matrix. */
typedef struct {
    double xx, yy, zz, xy, xz, yz;
} sym3;

/* Per-call joint geometry: trig of theta and alpha, joint axis z, offset r and S's linear part v = z x r,
 * all in link i's frame (see the header comment). */
typedef struct {
    double ct, st, ca, sa;
    vec3 z, r, v;
} joint_geom;

static const double zeros[LWR_NJ] = {0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0};

static vec3 v3(double x, double y, double z)
{
    vec3 o;
    o.x = x;
    o.y = y;
    o.z = z;
    return o;
}

static vec3 add(vec3 a, vec3 b) { return v3(a.x + b.x, a.y + b.y, a.z + b.z); }
static vec3 scale(vec3 a, double s) { return v3(s * a.x, s * a.y, s * a.z); }
static double dot(vec3 a, vec3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }

static vec3 cross(vec3 a, vec3 b)
{
    return v3(a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x);
}

/* R_i^T x: a frame i-1 vector in frame i coordinates (Rz(theta)^T, then Rx(alpha)^T). */
static vec3 rot_t(const joint_geom *g, vec3 x)
{
    const double w0 = g->ct * x.x + g->st * x.y;
    const double w1 = -g->st * x.x + g->ct * x.y;
    return v3(w0, g->ca * w1 + g->sa * x.z, -g->sa * w1 + g->ca * x.z);
}

/* R_i x: a frame i vector in frame i-1 coordinates (Rx(alpha), then Rz(theta)). */
static vec3 rot(const joint_geom *g, vec3 x)
{
    const double w1 = g->ca * x.y - g->sa * x.z;
    const double w2 = g->sa * x.y + g->ca * x.z;
    return v3(g->ct * x.x - g->st * w1, g->st * x.x + g->ct * w1, w2);
}

static vec3 sym_mul(const sym3 *J, vec3 x)
{
    return v3(J->xx * x.x + J->xy * x.y + J->xz * x.z,
              J->xy * x.x + J->yy * x.y + J->yz * x.z,
              J->xz * x.x + J->yz * x.y + J->zz * x.z);
}

/* R_i J R_i^T: rotate about x by alpha, then about z by theta (each a plane rotation). */
static sym3 sym_rot(const joint_geom *g, const sym3 *J)
{
    const double c = g->ca, s = g->sa, cc = c * c, ss = s * s, cs = c * s;
    const double C = g->ct, S = g->st, CC = C * C, SS = S * S, CS = C * S;
    const double xx = J->xx;
    const double yy = cc * J->yy - 2.0 * cs * J->yz + ss * J->zz;
    const double xy = c * J->xy - s * J->xz;
    const double xz = s * J->xy + c * J->xz;
    const double yz = cs * (J->yy - J->zz) + (cc - ss) * J->yz;
    sym3 o;
    o.xx = CC * xx - 2.0 * CS * xy + SS * yy;
    o.yy = SS * xx + 2.0 * CS * xy + CC * yy;
    o.zz = ss * J->yy + 2.0 * cs * J->yz + cc * J->zz;
    o.xy = CS * (xx - yy) + (CC - SS) * xy;
    o.xz = C * xz - S * yz;
    o.yz = S * xz + C * yz;
    return o;
}

/* Plane rotations: R x, R^T x for R = Rz(c, s) and R = Rx(c, s). */
static vec3 rz(double c, double s, vec3 x) { return v3(c * x.x - s * x.y, s * x.x + c * x.y, x.z); }
static vec3 rz_t(double c, double s, vec3 x) { return v3(c * x.x + s * x.y, -s * x.x + c * x.y, x.z); }
static vec3 rx(double c, double s, vec3 x) { return v3(x.x, c * x.y - s * x.z, s * x.y + c * x.z); }
static vec3 rx_t(double c, double s, vec3 x) { return v3(x.x, c * x.y + s * x.z, -s * x.y + c * x.z); }

/* R J R^T for symmetric J and R = Rz(c, s), R = Rx(c, s) (the two halves of sym_rot). */
static inline sym3 sym_rz(double C, double S, const sym3 *J)
{
    const double CC = C * C, SS = S * S, CS = C * S;
    sym3 o;
    o.xx = CC * J->xx - 2.0 * CS * J->xy + SS * J->yy;
    o.yy = SS * J->xx + 2.0 * CS * J->xy + CC * J->yy;
    o.zz = J->zz;
    o.xy = CS * (J->xx - J->yy) + (CC - SS) * J->xy;
    o.xz = C * J->xz - S * J->yz;
    o.yz = S * J->xz + C * J->yz;
    return o;
}

static inline sym3 sym_rx(double c, double s, const sym3 *J)
{
    const double cc = c * c, ss = s * s, cs = c * s;
    sym3 o;
    o.xx = J->xx;
    o.yy = cc * J->yy - 2.0 * cs * J->yz + ss * J->zz;
    o.zz = ss * J->yy + 2.0 * cs * J->yz + cc * J->zz;
    o.xy = c * J->xy - s * J->xz;
    o.xz = s * J->xy + c * J->xz;
    o.yz = cs * (J->yy - J->zz) + (cc - ss) * J->yz;
    return o;
}

/* Joint i's geometry from the trig of its theta (ct, st) and alpha (ca, sa). */
static void joint_fill(joint_geom *p, int i, double ct, double st, double ca, double sa)
{
    p->ct = ct;
    p->st = st;
    p->ca = ca;
    p->sa = sa;
    p->z = v3(0.0, sa, ca);
    p->r = v3(LWR_DH_A[i], LWR_DH_D[i] * sa, LWR_DH_D[i] * ca);
    p->v = cross(p->z, p->r);
}

/* Joint geometry at q; ca, sa: cos and sin of the DH alphas (NULL: computed here). */
static void geometry_trig(const double q[LWR_NJ], const double *ca, const double *sa, joint_geom g[LWR_NJ])
{
    int i;
    for (i = 0; i < LWR_NJ; ++i) {
        const double th = q[i] + LWR_DH_THETA[i];
        joint_fill(&g[i], i, cos(th), sin(th), ca != NULL ? ca[i] : cos(LWR_DH_ALPHA[i]),
                   sa != NULL ? sa[i] : sin(LWR_DH_ALPHA[i]));
    }
}

/* Geometry from a pose's trig and the link set's alphas. */
static void geometry_pose(const LwrLinks *L, const LwrPose *P, joint_geom g[LWR_NJ])
{
    int i;
    for (i = 0; i < LWR_NJ; ++i) {
        joint_fill(&g[i], i, P->cos_theta[i], P->sin_theta[i], L->cos_alpha[i], L->sin_alpha[i]);
    }
}

void lwr_pose(const double q[LWR_NJ], LwrPose *out)
{
    int i;
    for (i = 0; i < LWR_NJ; ++i) {
        const double th = q[i] + LWR_DH_THETA[i];
        out->cos_theta[i] = cos(th);
        out->sin_theta[i] = sin(th);
    }
}

static void geometry(const double q[LWR_NJ], joint_geom g[LWR_NJ]) { geometry_trig(q, NULL, NULL, g); }

/* Geometry with the alphas' trig precomputed in the link set (the same values). */
static void geometry_links(const LwrLinks *L, const double q[LWR_NJ], joint_geom g[LWR_NJ])
{
    geometry_trig(q, L->cos_alpha, L->sin_alpha, g);
}

/* Link i (frame F_i, about origin i) in its joint frame J_i (about origin i-1), where F_i sits at
 * s = (a_i, 0, d_i) with rotation Q = Rx(alpha_i): h' = Q h + m s, J' = Q J Q^T + 2 (s.hr) E - s hr^T -
 * hr s^T + m (|s|^2 E - s s^T), hr = Q h (the origin shift of crba_geom). */
static void joint_link(int i, double ca, double sa, const LwrLink *k, LwrLink *out)
{
    const vec3 s = v3(LWR_DH_A[i], 0.0, LWR_DH_D[i]);
    const double m = k->m;
    sym3 J;
    vec3 hr;
    double sh, ss;
    J.xx = k->J[0], J.yy = k->J[1], J.zz = k->J[2], J.xy = k->J[3], J.xz = k->J[4], J.yz = k->J[5];
    J = sym_rx(ca, sa, &J);
    hr = rx(ca, sa, v3(k->h[0], k->h[1], k->h[2]));
    sh = dot(s, hr);
    ss = dot(s, s);
    out->m = m;
    out->h[0] = hr.x + m * s.x;
    out->h[1] = hr.y + m * s.y;
    out->h[2] = hr.z + m * s.z;
    out->J[0] = J.xx + 2.0 * (sh - s.x * hr.x) + m * (ss - s.x * s.x);
    out->J[1] = J.yy + 2.0 * (sh - s.y * hr.y) + m * (ss - s.y * s.y);
    out->J[2] = J.zz + 2.0 * (sh - s.z * hr.z) + m * (ss - s.z * s.z);
    out->J[3] = J.xy - s.x * hr.y - hr.x * s.y - m * s.x * s.y;
    out->J[4] = J.xz - s.x * hr.z - hr.x * s.z - m * s.x * s.z;
    out->J[5] = J.yz - s.y * hr.z - hr.y * s.z - m * s.y * s.z;
}

void lwr_links_make(const double *mass, const double *com, const double *inertia, LwrLinks *out)
{
    int i;
    for (i = 0; i < LWR_NJ; ++i) {
        out->cos_alpha[i] = cos(LWR_DH_ALPHA[i]);
        out->sin_alpha[i] = sin(LWR_DH_ALPHA[i]);
        /* parallel axis: J = I_c + m (|c|^2 E - c c^T), h = m c */
        const double mi = mass[i];
        const double *c = &com[3 * i];
        const double *I = &inertia[6 * i]; /* xx, yy, zz, xy, xz, yz */
        const double cc = c[0] * c[0] + c[1] * c[1] + c[2] * c[2];
        LwrLink *k = &out->link[i];
        k->m = mi;
        k->h[0] = mi * c[0];
        k->h[1] = mi * c[1];
        k->h[2] = mi * c[2];
        k->J[0] = I[0] + mi * (cc - c[0] * c[0]);
        k->J[1] = I[1] + mi * (cc - c[1] * c[1]);
        k->J[2] = I[2] + mi * (cc - c[2] * c[2]);
        k->J[3] = I[3] - mi * c[0] * c[1];
        k->J[4] = I[4] - mi * c[0] * c[2];
        k->J[5] = I[5] - mi * c[1] * c[2];
        joint_link(i, out->cos_alpha[i], out->sin_alpha[i], k, &out->joint[i]);
    }
}

void lwr_links_nominal(LwrLinks *out) { lwr_links_make(LWR_MASS, &LWR_COM[0][0], &LWR_INERTIA[0][0], out); }

/* Link i of set L: mass m, first moment h and inertia J about origin i, in frame i. */
static void link_inertia(const LwrLinks *L, int i, double *m, vec3 *h, sym3 *J)
{
    const LwrLink *k = &L->link[i];
    *m = k->m;
    *h = v3(k->h[0], k->h[1], k->h[2]);
    J->xx = k->J[0];
    J->yy = k->J[1];
    J->zz = k->J[2];
    J->xy = k->J[3];
    J->xz = k->J[4];
    J->yz = k->J[5];
}

/* Recursive Newton-Euler on precomputed geometry: tau = M qdd + C qd - (generalised force of gravity)
 * - J_tip^T f_tip - J_wall^T f_wall, the last two when ext is not NULL: the forces act on link 7 at
 * points on its z axis, so they enter as an external wrench on link 7 (no Jacobian needed). */
static void rnea_geom(const LwrLinks *L, const joint_geom g[LWR_NJ], const double qd[LWR_NJ],
                      const double qdd[LWR_NJ], const double gravity[3], const LwrToolForces *ext,
                      double tau[LWR_NJ])
{
    vec3 f[LWR_NJ], n[LWR_NJ];
    /* Base acceleration -g stands in for gravity on every link. */
    vec3 w = v3(0.0, 0.0, 0.0), dw = w, a = v3(-gravity[0], -gravity[1], -gravity[2]);
    vec3 fa = v3(0.0, 0.0, 0.0), fb = fa; /* the external forces, carried into frame 7 */
    int i;

    if (ext != NULL) {
        fa = v3(ext->f_tip[0], ext->f_tip[1], ext->f_tip[2]);
        fb = v3(ext->f_wall[0], ext->f_wall[1], ext->f_wall[2]);
    }

    for (i = 0; i < LWR_NJ; ++i) {
        const joint_geom *p = &g[i];
        double m;
        vec3 h, wr;
        sym3 J;
        link_inertia(L, i, &m, &h, &J);
        wr = rot_t(p, w);
        w = add(wr, scale(p->z, qd[i]));
        /* dw = R^T dw_{i-1} + z qdd + (R^T w_{i-1}) x z qd */
        dw = add(rot_t(p, dw), add(scale(p->z, qdd[i]), scale(cross(wr, p->z), qd[i])));
        /* origin i is fixed on link i, and origin i-1 is on joint i's axis:
         * a = R^T a_{i-1} + dw x r + w x (w x r) */
        a = add(rot_t(p, a), add(cross(dw, p->r), cross(w, cross(w, p->r))));
        /* net force and moment about origin i: f = m a + dw x h + w x (w x h), n = J dw + w x J w + h x a */
        f[i] = add(scale(a, m), add(cross(dw, h), cross(w, cross(w, h))));
        n[i] = add(add(sym_mul(&J, dw), cross(w, sym_mul(&J, w))), cross(h, a));
        if (ext != NULL) {
            fa = rot_t(p, fa);
            fb = rot_t(p, fb);
        }
    }
    if (ext != NULL) {
        /* link 7 needs that much less from its joint: f -= fa + fb, n -= (d_a e_z) x fa + (d_b e_z) x fb */
        const double da = ext->tip_offset, db = ext->wall_offset;
        f[LWR_NJ - 1] = add(f[LWR_NJ - 1], scale(add(fa, fb), -1.0));
        n[LWR_NJ - 1] = add(n[LWR_NJ - 1], v3(da * fa.y + db * fb.y, -da * fa.x - db * fb.x, 0.0));
    }

    /* Backward: wrench (n about origin i, f) that link i-1 exerts on the subtree from link i. */
    for (i = LWR_NJ - 1; i >= 0; --i) {
        const joint_geom *p = &g[i];
        tau[i] = dot(p->z, n[i]) + dot(p->v, f[i]);
        if (i > 0) {
            /* to frame i-1 about origin i-1: f' = R f, n' = R (n + r x f) */
            n[i - 1] = add(n[i - 1], rot(p, add(n[i], cross(p->r, f[i]))));
            f[i - 1] = add(f[i - 1], rot(p, f[i]));
        }
    }
}

/* The Newton-Euler recursion at rest (qd = qdd = 0, no external force): the gravity torques g(q), the
 * same numbers as rnea_geom with zero rates (the terms dropped here are exact zeros there). */
static void gravity_geom(const LwrLinks *L, const joint_geom g[LWR_NJ], const double gravity[3], double tau[LWR_NJ])
{
    vec3 f[LWR_NJ], n[LWR_NJ];
    vec3 a = v3(-gravity[0], -gravity[1], -gravity[2]);
    int i;
    for (i = 0; i < LWR_NJ; ++i) {
        const LwrLink *k = &L->link[i];
        a = rot_t(&g[i], a);
        f[i] = scale(a, k->m);
        n[i] = cross(v3(k->h[0], k->h[1], k->h[2]), a);
    }
    for (i = LWR_NJ - 1; i >= 0; --i) {
        const joint_geom *p = &g[i];
        tau[i] = dot(p->z, n[i]) + dot(p->v, f[i]);
        if (i > 0) {
            n[i - 1] = add(n[i - 1], rot(p, add(n[i], cross(p->r, f[i]))));
            f[i - 1] = add(f[i - 1], rot(p, f[i]));
        }
    }
}

/* Composite-rigid-body mass matrix on precomputed geometry (M fully filled, symmetric). */
static void crba_geom(const LwrLinks *L, const joint_geom g[LWR_NJ], double M[LWR_NJ * LWR_NJ])
{
    /* Composite inertia of the subtree from link i, in frame i about origin i. */
    double cm[LWR_NJ];
    vec3 ch[LWR_NJ];
    sym3 cJ[LWR_NJ];
    int i, j;

    for (i = 0; i < LWR_NJ; ++i)
        link_inertia(L, i, &cm[i], &ch[i], &cJ[i]);

    for (i = LWR_NJ - 1; i >= 0; --i) {
        const joint_geom *p = &g[i];
        const double m = cm[i];
        const vec3 h = ch[i];
        /* spatial force of a unit rate of joint i: n = J z + h x v, f = m v + z x h */
        vec3 n = add(sym_mul(&cJ[i], p->z), cross(h, p->v));
        vec3 f = add(scale(p->v, m), cross(p->z, h));
        M[i * LWR_NJ + i] = dot(p->z, n) + dot(p->v, f);

        for (j = i; j > 0; --j) {
            const joint_geom *pj = &g[j];
            const joint_geom *pp = &g[j - 1];
            double val;
            /* to frame j-1 about origin j-1: f' = R f, n' = R (n + r x f) */
            n = rot(pj, add(n, cross(pj->r, f)));
            f = rot(pj, f);
            val = dot(pp->z, n) + dot(pp->v, f);
            M[i * LWR_NJ + (j - 1)] = val;
            M[(j - 1) * LWR_NJ + i] = val;
        }

        if (i > 0) {
            /* Add this composite to the parent's: rotate by R_i and move the origin by s = R_i r_i:
             * h' = hr + m s, J' = R J R^T + 2 (s.hr) E - s hr^T - hr s^T + m (|s|^2 E - s s^T), hr = R h. */
            const vec3 s = rot(p, p->r);
            const vec3 hr = rot(p, h);
            const sym3 Jr = sym_rot(p, &cJ[i]);
            const double sh = dot(s, hr), ss = dot(s, s);
            sym3 *P = &cJ[i - 1];
            cm[i - 1] += m;
            ch[i - 1] = add(ch[i - 1], add(hr, scale(s, m)));
            P->xx += Jr.xx + 2.0 * (sh - s.x * hr.x) + m * (ss - s.x * s.x);
            P->yy += Jr.yy + 2.0 * (sh - s.y * hr.y) + m * (ss - s.y * s.y);
            P->zz += Jr.zz + 2.0 * (sh - s.z * hr.z) + m * (ss - s.z * s.z);
            P->xy += Jr.xy - s.x * hr.y - hr.x * s.y - m * s.x * s.y;
            P->xz += Jr.xz - s.x * hr.z - hr.x * s.z - m * s.x * s.z;
            P->yz += Jr.yz - s.y * hr.z - hr.y * s.z - m * s.y * s.z;
        }
    }
}

/* ---- articulated-body forward dynamics (Featherstone's ABA, O(n)) ----
 * Featherstone, Rigid Body Dynamics Algorithms (2008), table 7.1. Spatial motion vectors are (angular;
 * linear), force vectors (moment; force). Here each link's quantities are in its JOINT frame J_i =
 * F_{i-1} Rz(theta_i): origin i-1, z along joint i's axis, so the motion subspace is S = (e_z; 0) and
 * S^T I S, I S, S^T f are picks of components, not products. Link i's frame is F_i = J_i Tz(d) Tx(a)
 * Rx(alpha): its origin is p_i = (a_i, 0, d_i) in J_i and its rotation Q_i = Rx(alpha_i), so J_{i+1}
 * sits at p_i in J_i with rotation E = Q_i Rz(theta_{i+1}). The link inertias in the joint frames are
 * constant (LwrLinks.joint, made once by lwr_links_make). The helpers the recursion calls per joint are
 * `static inline` where GCC at -O2 would otherwise keep them as calls (0.60 -> 0.53 us per call measured). */

/* Where joint frame i sits in joint frame i-1 (the base frame for i = 0): rotation E = Rx(ca, sa) Rz(ct, st)
 * (ct, st of theta_i; ca, sa of the parent link's alpha_{i-1}) and origin p = (a_{i-1}, 0, d_{i-1}). */
typedef struct {
    double ct, st, ca, sa;
    vec3 p;
} jframe;

/* General 3x3 matrix, row-major. */
typedef struct {
    double a[3][3];
} mat3;

/* A symmetric 6x6 articulated inertia [[A, B], [B^T, C]] (A, C symmetric). */
typedef struct {
    sym3 A;
    mat3 B;
    sym3 C;
} inertia6;

static vec3 row(const mat3 *B, int r) { return v3(B->a[r][0], B->a[r][1], B->a[r][2]); }
static vec3 col(const mat3 *B, int c) { return v3(B->a[0][c], B->a[1][c], B->a[2][c]); }
static void set_row(mat3 *B, int r, vec3 x) { B->a[r][0] = x.x, B->a[r][1] = x.y, B->a[r][2] = x.z; }
static void set_col(mat3 *B, int c, vec3 x) { B->a[0][c] = x.x, B->a[1][c] = x.y, B->a[2][c] = x.z; }

/* B <- R B R^T for the plane rotations R = Rz(c, s) (axes 0, 1) and R = Rx(c, s) (axes 1, 2): rows, then
 * columns, written out. */
static void mat_rz(mat3 *B, double c, double s)
{
    double (*a)[3] = B->a;
    double t0, t1, t2;
    t0 = a[0][0], t1 = a[0][1], t2 = a[0][2];
    a[0][0] = c * t0 - s * a[1][0], a[0][1] = c * t1 - s * a[1][1], a[0][2] = c * t2 - s * a[1][2];
    a[1][0] = s * t0 + c * a[1][0], a[1][1] = s * t1 + c * a[1][1], a[1][2] = s * t2 + c * a[1][2];
    t0 = a[0][0], t1 = a[1][0], t2 = a[2][0];
    a[0][0] = c * t0 - s * a[0][1], a[1][0] = c * t1 - s * a[1][1], a[2][0] = c * t2 - s * a[2][1];
    a[0][1] = s * t0 + c * a[0][1], a[1][1] = s * t1 + c * a[1][1], a[2][1] = s * t2 + c * a[2][1];
}

static void mat_rx(mat3 *B, double c, double s)
{
    double (*a)[3] = B->a;
    double t0, t1, t2;
    t0 = a[1][0], t1 = a[1][1], t2 = a[1][2];
    a[1][0] = c * t0 - s * a[2][0], a[1][1] = c * t1 - s * a[2][1], a[1][2] = c * t2 - s * a[2][2];
    a[2][0] = s * t0 + c * a[2][0], a[2][1] = s * t1 + c * a[2][1], a[2][2] = s * t2 + c * a[2][2];
    t0 = a[0][1], t1 = a[1][1], t2 = a[2][1];
    a[0][1] = c * t0 - s * a[0][2], a[1][1] = c * t1 - s * a[1][2], a[2][1] = c * t2 - s * a[2][2];
    a[0][2] = s * t0 + c * a[0][2], a[1][2] = s * t1 + c * a[1][2], a[2][2] = s * t2 + c * a[2][2];
}

/* p x w for p = (a, 0, d) (a joint frame's origin in its parent, see jframe). */
static vec3 cross_p(vec3 p, vec3 w) { return v3(-p.z * w.y, p.z * w.x - p.x * w.z, p.x * w.y); }

/* (A w + B v; B^T w + C v) for a motion with zero z components (w.z = v.z = 0), as c = v x (e_z qd) is. */
static void inertia_mul_xy(const inertia6 *I, vec3 w, vec3 v, vec3 *n, vec3 *f)
{
    const sym3 *A = &I->A, *C = &I->C;
    const mat3 *B = &I->B;
    *n = v3(A->xx * w.x + A->xy * w.y + B->a[0][0] * v.x + B->a[0][1] * v.y,
            A->xy * w.x + A->yy * w.y + B->a[1][0] * v.x + B->a[1][1] * v.y,
            A->xz * w.x + A->yz * w.y + B->a[2][0] * v.x + B->a[2][1] * v.y);
    *f = v3(B->a[0][0] * w.x + B->a[1][0] * w.y + C->xx * v.x + C->xy * v.y,
            B->a[0][1] * w.x + B->a[1][1] * w.y + C->xy * v.x + C->yy * v.y,
            B->a[0][2] * w.x + B->a[1][2] * w.y + C->xz * v.x + C->yz * v.y);
}

/* A rigid link's spatial inertia: A = J, B = [h]x, C = m E. */
static void inertia_rigid(const LwrLink *k, inertia6 *I)
{
    const double *h = k->h;
    I->A.xx = k->J[0], I->A.yy = k->J[1], I->A.zz = k->J[2];
    I->A.xy = k->J[3], I->A.xz = k->J[4], I->A.yz = k->J[5];
    I->B.a[0][0] = 0.0, I->B.a[0][1] = -h[2], I->B.a[0][2] = h[1];
    I->B.a[1][0] = h[2], I->B.a[1][1] = 0.0, I->B.a[1][2] = -h[0];
    I->B.a[2][0] = -h[1], I->B.a[2][1] = h[0], I->B.a[2][2] = 0.0;
    I->C.xx = I->C.yy = I->C.zz = k->m;
    I->C.xy = I->C.xz = I->C.yz = 0.0;
}

/* P += X^T Ia X, child (joint frame i) to parent (joint frame i-1): rotate each block by E = Q Rz, then move
 * the origin from the child's (at p in the parent) to the parent's. With T = [[E, 0], [-[p]x, E]] the
 * moved inertia is T^T I T = [[A + K + K^T - [p]x C [p]x, B'], [B'^T, C]], B' = B + [p]x C, K = [p]x B^T;
 * as K - [p]x C [p]x = [p]x B'^T, A' = A + K^T + [p]x B'^T (three cross products per column). */
static inline void inertia_to_parent(const jframe *e, const inertia6 *Ia, inertia6 *P)
{
    const vec3 p = e->p;
    sym3 A, C;
    mat3 B, K, N;
    vec3 bt[3], ccol[3];
    int j, k;
    A = sym_rz(e->ct, e->st, &Ia->A);
    A = sym_rx(e->ca, e->sa, &A);
    C = sym_rz(e->ct, e->st, &Ia->C);
    C = sym_rx(e->ca, e->sa, &C);
    B = Ia->B;
    mat_rz(&B, e->ct, e->st);
    mat_rx(&B, e->ca, e->sa);
    for (k = 0; k < 3; ++k) {
        set_col(&K, k, cross_p(p, row(&B, k))); /* K = [p]x B^T, column k = p x (row k of B) */
    }
    ccol[0] = v3(C.xx, C.xy, C.xz);
    ccol[1] = v3(C.xy, C.yy, C.yz);
    ccol[2] = v3(C.xz, C.yz, C.zz);
    for (k = 0; k < 3; ++k) {
        bt[k] = add(col(&B, k), cross_p(p, ccol[k])); /* column k of B' = B + [p]x C */
    }
    for (k = 0; k < 3; ++k) {
        set_col(&B, k, bt[k]);
    }
    for (k = 0; k < 3; ++k) {
        set_col(&N, k, cross_p(p, row(&B, k))); /* [p]x B'^T, column k = p x (row k of B') */
    }
    P->A.xx += A.xx + K.a[0][0] + N.a[0][0];
    P->A.yy += A.yy + K.a[1][1] + N.a[1][1];
    P->A.zz += A.zz + K.a[2][2] + N.a[2][2];
    P->A.xy += A.xy + K.a[1][0] + N.a[0][1];
    P->A.xz += A.xz + K.a[2][0] + N.a[0][2];
    P->A.yz += A.yz + K.a[2][1] + N.a[1][2];
    P->C.xx += C.xx, P->C.yy += C.yy, P->C.zz += C.zz, P->C.xy += C.xy, P->C.xz += C.xz, P->C.yz += C.yz;
    for (j = 0; j < 3; ++j) {
        for (k = 0; k < 3; ++k) {
            P->B.a[j][k] += B.a[j][k];
        }
    }
}

/* I -= U U^T / D with U = I S = (A e_z; B^T e_z), D = A_zz: the result has I S = 0, i.e. zeros in A's
 * last row and column and in B's last row, set exactly (the subtraction would leave rounding residue). */
static void inertia_sub_outer(inertia6 *I, vec3 ua, vec3 ul, double D)
{
    const double sx = ua.x / D, sy = ua.y / D;
    const vec3 sl = scale(ul, 1.0 / D);
    I->A.xx -= ua.x * sx, I->A.yy -= ua.y * sy, I->A.xy -= ua.x * sy;
    I->A.xz = I->A.yz = I->A.zz = 0.0;
    I->C.xx -= ul.x * sl.x, I->C.yy -= ul.y * sl.y, I->C.zz -= ul.z * sl.z;
    I->C.xy -= ul.x * sl.y, I->C.xz -= ul.x * sl.z, I->C.yz -= ul.y * sl.z;
    set_row(&I->B, 0, add(row(&I->B, 0), scale(ul, -sx)));
    set_row(&I->B, 1, add(row(&I->B, 1), scale(ul, -sy)));
    set_row(&I->B, 2, v3(0.0, 0.0, 0.0));
}

/* A motion (w; v) of the parent's joint frame in the child's: w' = E^T w, v' = E^T (v + w x p). */
static inline void motion_to_child(const jframe *e, vec3 *w, vec3 *v)
{
    const vec3 vp = add(*v, scale(cross_p(e->p, *w), -1.0));
    *w = rz_t(e->ct, e->st, rx_t(e->ca, e->sa, *w));
    *v = rz_t(e->ct, e->st, rx_t(e->ca, e->sa, vp));
}

/* A force (n; f) of the child's joint frame in the parent's: f' = E f, n' = E n + p x f'. */
static inline void force_to_parent(const jframe *e, vec3 n, vec3 f, vec3 *np, vec3 *fp)
{
    const vec3 fe = rx(e->ca, e->sa, rz(e->ct, e->st, f));
    *np = add(*np, add(rx(e->ca, e->sa, rz(e->ct, e->st, n)), cross_p(e->p, fe)));
    *fp = add(*fp, fe);
}

/* The joint frames at pose P (see jframe). */
static void joint_frames(const LwrLinks *L, const LwrPose *P, jframe e[LWR_NJ])
{
    int i;
    for (i = 0; i < LWR_NJ; ++i) {
        e[i].ct = P->cos_theta[i];
        e[i].st = P->sin_theta[i];
        e[i].ca = i > 0 ? L->cos_alpha[i - 1] : 1.0;
        e[i].sa = i > 0 ? L->sin_alpha[i - 1] : 0.0;
        e[i].p = i > 0 ? v3(LWR_DH_A[i - 1], 0.0, LWR_DH_D[i - 1]) : v3(0.0, 0.0, 0.0);
    }
}

/* The tool forces as a wrench (n; f) on link 7 in joint frame 7: they act at the points at tip_offset and
 * wall_offset along the flange z axis Rx(alpha_7) e_z from the flange origin (a_7, 0, d_7). */
static void tool_wrench(const LwrLinks *L, const jframe e[LWR_NJ], const LwrToolForces *ext, vec3 *n, vec3 *f)
{
    const int l = LWR_NJ - 1;
    const vec3 o = v3(LWR_DH_A[l], 0.0, LWR_DH_D[l]), z = v3(0.0, -L->sin_alpha[l], L->cos_alpha[l]);
    vec3 fa = v3(ext->f_tip[0], ext->f_tip[1], ext->f_tip[2]);
    vec3 fb = v3(ext->f_wall[0], ext->f_wall[1], ext->f_wall[2]);
    vec3 zero = v3(0.0, 0.0, 0.0);
    int i;
    for (i = 0; i < LWR_NJ; ++i) { /* base -> joint frame 7: the rotations of motion_to_child */
        vec3 va = zero, vb = zero;
        motion_to_child(&e[i], &fa, &va);
        motion_to_child(&e[i], &fb, &vb);
    }
    *f = add(fa, fb);
    *n = add(cross(add(o, scale(z, ext->tip_offset)), fa), cross(add(o, scale(z, ext->wall_offset)), fb));
}

/* Featherstone's articulated-body algorithm (RBDA table 7.1) in joint frames at pose P: qdd from tau,
 * gravity and the tool forces ext (NULL: none). Returns 1 if a joint's articulated inertia D_i = S^T IA S
 * is not positive (the mass matrix is then not positive definite) or not finite, else 0. */
static int aba_pose(const LwrLinks *L, const LwrPose *P, const double qd[LWR_NJ], const double tau[LWR_NJ],
                    const double gravity[3], const LwrToolForces *ext, double qdd[LWR_NJ])
{
    jframe e[LWR_NJ];
    inertia6 IA[LWR_NJ];
    vec3 cw[LWR_NJ], cl[LWR_NJ], pn[LWR_NJ], pf[LWR_NJ], Ua[LWR_NJ], Ul[LWR_NJ];
    double D[LWR_NJ], u[LWR_NJ];
    vec3 w = v3(0.0, 0.0, 0.0), v = w, aw = w, al = v3(-gravity[0], -gravity[1], -gravity[2]);
    int i;

    joint_frames(L, P, e);
    /* Outward: velocities, c = v x (e_z qd), bias forces p = v x* I v with I v = (J w + h x v; m v + w x h). */
    for (i = 0; i < LWR_NJ; ++i) {
        const LwrLink *k = &L->joint[i];
        const vec3 h = v3(k->h[0], k->h[1], k->h[2]);
        sym3 J;
        vec3 hn, hf;
        motion_to_child(&e[i], &w, &v);
        w.z += qd[i];
        cw[i] = v3(w.y * qd[i], -w.x * qd[i], 0.0);
        cl[i] = v3(v.y * qd[i], -v.x * qd[i], 0.0);
        J.xx = k->J[0], J.yy = k->J[1], J.zz = k->J[2], J.xy = k->J[3], J.xz = k->J[4], J.yz = k->J[5];
        hn = add(sym_mul(&J, w), cross(h, v));
        hf = add(scale(v, k->m), cross(w, h));
        pn[i] = add(cross(w, hn), cross(v, hf));
        pf[i] = cross(w, hf);
        inertia_rigid(k, &IA[i]);
    }
    if (ext != NULL) {
        vec3 n, f;
        tool_wrench(L, e, ext, &n, &f);
        pn[LWR_NJ - 1] = add(pn[LWR_NJ - 1], scale(n, -1.0));
        pf[LWR_NJ - 1] = add(pf[LWR_NJ - 1], scale(f, -1.0));
    }
    /* Inward: U = IA S, D = S^T U, u = tau - S^T p, then the articulated inertia and bias to the parent. */
    for (i = LWR_NJ - 1; i >= 0; --i) {
        const inertia6 *I = &IA[i];
        Ua[i] = v3(I->A.xz, I->A.yz, I->A.zz);
        Ul[i] = row(&I->B, 2);
        D[i] = I->A.zz;
        if (!(D[i] > 0.0) || !isfinite(D[i])) {
            return 1;
        }
        u[i] = tau[i] - pn[i].z;
        if (i > 0) {
            const double ud = u[i] / D[i];
            vec3 an, af;
            inertia_sub_outer(&IA[i], Ua[i], Ul[i], D[i]);
            inertia_mul_xy(&IA[i], cw[i], cl[i], &an, &af);
            an = add(add(pn[i], an), scale(Ua[i], ud));
            af = add(add(pf[i], af), scale(Ul[i], ud));
            inertia_to_parent(&e[i], &IA[i], &IA[i - 1]);
            force_to_parent(&e[i], an, af, &pn[i - 1], &pf[i - 1]);
        }
    }
    /* Outward: accelerations from the base's -g (which stands in for gravity on every link). */
    for (i = 0; i < LWR_NJ; ++i) {
        motion_to_child(&e[i], &aw, &al);
        aw = add(aw, cw[i]);
        al = add(al, cl[i]);
        qdd[i] = (u[i] - dot(Ua[i], aw) - dot(Ul[i], al)) / D[i];
        aw.z += qdd[i];
    }
    return 0;
}

/* A frame in the base frame: origin o and rotation matrix columns x, y, z. */
typedef struct {
    vec3 o, x, y, z;
} frame;

/* A x for a frame's rotation A = [x y z]. */
static vec3 frame_mul(const frame *A, double a, double b, double c)
{
    return add(add(scale(A->x, a), scale(A->y, b)), scale(A->z, c));
}

/* DH frames 0..7 in the base frame: F_i = F_{i-1} Rz(theta) Tz(d) Tx(a) Rx(alpha). */
static void frames(const joint_geom g[LWR_NJ], frame F[LWR_NJ + 1])
{
    int i;
    F[0].o = v3(0.0, 0.0, 0.0);
    F[0].x = v3(1.0, 0.0, 0.0);
    F[0].y = v3(0.0, 1.0, 0.0);
    F[0].z = v3(0.0, 0.0, 1.0);
    for (i = 0; i < LWR_NJ; ++i) {
        const joint_geom *p = &g[i];
        const frame *A = &F[i];
        frame *B = &F[i + 1];
        const double a = LWR_DH_A[i];
        /* columns of Rz(theta) Rx(alpha): (ct, st, 0), (-st ca, ct ca, sa), (st sa, -ct sa, ca) */
        B->x = frame_mul(A, p->ct, p->st, 0.0);
        B->y = frame_mul(A, -p->st * p->ca, p->ct * p->ca, p->sa);
        B->z = frame_mul(A, p->st * p->sa, -p->ct * p->sa, p->ca);
        B->o = add(A->o, frame_mul(A, a * p->ct, a * p->st, LWR_DH_D[i]));
    }
}

static void flange_frame(const double q[LWR_NJ], frame *out)
{
    joint_geom g[LWR_NJ];
    frame F[LWR_NJ + 1];
    geometry(q, g);
    frames(g, F);
    *out = F[LWR_NJ];
}

void lwr_flange_pose(const double q[LWR_NJ], double T[16])
{
    frame f;
    flange_frame(q, &f);
    const vec3 col[4] = {f.x, f.y, f.z, f.o};
    int c;
    for (c = 0; c < 4; ++c) {
        T[c] = col[c].x;
        T[4 + c] = col[c].y;
        T[8 + c] = col[c].z;
        T[12 + c] = (c == 3) ? 1.0 : 0.0;
    }
}

void lwr_tool(const double q[LWR_NJ], double tool_length, double p_tip[3], double u_tool[3],
              double p_flange[3])
{
    frame f;
    vec3 tip;
    flange_frame(q, &f);
    tip = add(f.o, scale(f.z, tool_length));
    p_tip[0] = tip.x;
    p_tip[1] = tip.y;
    p_tip[2] = tip.z;
    u_tool[0] = -f.z.x;
    u_tool[1] = -f.z.y;
    u_tool[2] = -f.z.z;
    p_flange[0] = f.o.x;
    p_flange[1] = f.o.y;
    p_flange[2] = f.o.z;
}

/* Linear-velocity Jacobian of point p (base frame) on link 7: column i = z_{i-1} x (p - o_{i-1}). */
static void point_jacobian(const frame F[LWR_NJ + 1], vec3 p, double J[3 * LWR_NJ])
{
    int i;
    for (i = 0; i < LWR_NJ; ++i) {
        const vec3 c = cross(F[i].z, add(p, scale(F[i].o, -1.0)));
        J[i] = c.x;
        J[LWR_NJ + i] = c.y;
        J[2 * LWR_NJ + i] = c.z;
    }
}

void lwr_tip_jacobian(const double q[LWR_NJ], double tool_length, double J[3 * LWR_NJ])
{
    joint_geom g[LWR_NJ];
    frame F[LWR_NJ + 1];
    geometry(q, g);
    frames(g, F);
    point_jacobian(F, add(F[LWR_NJ].o, scale(F[LWR_NJ].z, tool_length)), J);
}

void lwr_tool_jacobians(const double q[LWR_NJ], double tool_length, double J_tip[3 * LWR_NJ],
                        double J_flange[3 * LWR_NJ])
{
    joint_geom g[LWR_NJ];
    frame F[LWR_NJ + 1];
    geometry(q, g);
    frames(g, F);
    point_jacobian(F, add(F[LWR_NJ].o, scale(F[LWR_NJ].z, tool_length)), J_tip);
    point_jacobian(F, F[LWR_NJ].o, J_flange);
}

void lwr_rnea_links(const LwrLinks *L, const double q[LWR_NJ], const double qd[LWR_NJ],
                    const double qdd[LWR_NJ], const double gravity[3], double tau[LWR_NJ])
{
    joint_geom g[LWR_NJ];
    geometry_links(L, q, g);
    rnea_geom(L, g, qd, qdd, gravity, NULL, tau);
}

void lwr_mass_matrix_links(const LwrLinks *L, const double q[LWR_NJ], double M[LWR_NJ * LWR_NJ])
{
    joint_geom g[LWR_NJ];
    geometry_links(L, q, g);
    crba_geom(L, g, M);
}

void lwr_gravity_links(const LwrLinks *L, const double q[LWR_NJ], const double gravity[3], double g_out[LWR_NJ])
{
    joint_geom g[LWR_NJ];
    geometry_links(L, q, g);
    gravity_geom(L, g, gravity, g_out);
}

int lwr_forward_dynamics_links(const LwrLinks *L, const double q[LWR_NJ], const double qd[LWR_NJ],
                               const double tau[LWR_NJ], const double gravity[3], double qdd[LWR_NJ])
{
    return lwr_forward_dynamics_tool(L, q, qd, tau, gravity, NULL, qdd);
}

int lwr_forward_dynamics_pose(const LwrLinks *L, const LwrPose *P, const double qd[LWR_NJ],
                              const double tau[LWR_NJ], const double gravity[3], const LwrToolForces *ext,
                              double qdd[LWR_NJ])
{
    return aba_pose(L, P, qd, tau, gravity, ext, qdd);
}

void lwr_gravity_pose(const LwrLinks *L, const LwrPose *P, const double gravity[3], double g_out[LWR_NJ])
{
    joint_geom g[LWR_NJ];
    geometry_pose(L, P, g);
    gravity_geom(L, g, gravity, g_out);
}

int lwr_forward_dynamics_tool(const LwrLinks *L, const double q[LWR_NJ], const double qd[LWR_NJ],
                              const double tau[LWR_NJ], const double gravity[3], const LwrToolForces *ext,
                              double qdd[LWR_NJ])
{
    LwrPose P;
    lwr_pose(q, &P);
    return lwr_forward_dynamics_pose(L, &P, qd, tau, gravity, ext, qdd);
}

/* ---- the nominal table's links */

void lwr_rnea(const double q[LWR_NJ], const double qd[LWR_NJ], const double qdd[LWR_NJ],
              const double gravity[3], double tau[LWR_NJ])
{
    LwrLinks L;
    lwr_links_nominal(&L);
    lwr_rnea_links(&L, q, qd, qdd, gravity, tau);
}

void lwr_mass_matrix(const double q[LWR_NJ], double M[LWR_NJ * LWR_NJ])
{
    LwrLinks L;
    lwr_links_nominal(&L);
    lwr_mass_matrix_links(&L, q, M);
}

void lwr_gravity(const double q[LWR_NJ], const double gravity[3], double g[LWR_NJ])
{
    LwrLinks L;
    lwr_links_nominal(&L);
    lwr_gravity_links(&L, q, gravity, g);
}

void lwr_coriolis(const double q[LWR_NJ], const double qd[LWR_NJ], double c[LWR_NJ])
{
    LwrLinks L;
    lwr_links_nominal(&L);
    lwr_rnea_links(&L, q, qd, zeros, zeros, c);
}

int lwr_forward_dynamics(const double q[LWR_NJ], const double qd[LWR_NJ], const double tau[LWR_NJ],
                         const double gravity[3], double qdd[LWR_NJ])
{
    LwrLinks L;
    lwr_links_nominal(&L);
    return lwr_forward_dynamics_links(&L, q, qd, tau, gravity, qdd);
}

/* ---- joint limits, shared by the arm FMUs */

double lwr_endstop_torque(int k, double q, double qd, double endstop_scale)
{
    const double ks = endstop_scale * LWR_SERVO_K[k];
    const double ds = sqrt(endstop_scale) * LWR_SERVO_D[k];
    double push;
    if (q > LWR_Q_MAX[k]) {
        push = ks * (q - LWR_Q_MAX[k]) + ds * qd;
        return push > 0.0 ? -push : 0.0;
    }
    if (q < LWR_Q_MIN[k]) {
        push = ks * (LWR_Q_MIN[k] - q) - ds * qd;
        return push > 0.0 ? push : 0.0;
    }
    return 0.0;
}

void lwr_limit_flags(const double q[LWR_NJ], const double qd[LWR_NJ], int flags[LWR_NJ])
{
    int k;
    for (k = 0; k < LWR_NJ; ++k) {
        flags[k] = ((q[k] <= LWR_Q_MIN[k] || q[k] >= LWR_Q_MAX[k]) ? 1 : 0) | (fabs(qd[k]) > LWR_QD_MAX[k] ? 2 : 0);
    }
}

void lwr_limit_indicators(const double q[LWR_NJ], const double qd[LWR_NJ], double z[2 * LWR_NJ])
{
    int k;
    for (k = 0; k < LWR_NJ; ++k) {
        z[k] = (q[k] - LWR_Q_MIN[k]) * (LWR_Q_MAX[k] - q[k]);
        z[LWR_NJ + k] = LWR_QD_MAX[k] - fabs(qd[k]);
    }
}

const LwrToolForces *lwr_tool_forces(const double f_tip[3], const double f_wall[3], double tool_length,
                                     double wall_from_tip, LwrToolForces *out)
{
    int j, any = 0;
    for (j = 0; j < 3; ++j) {
        out->f_tip[j] = f_tip[j];
        out->f_wall[j] = f_wall[j];
        any |= f_tip[j] != 0.0 || f_wall[j] != 0.0;
    }
    out->tip_offset = tool_length;
    out->wall_offset = tool_length - wall_from_tip;
    return any ? out : NULL;
}
