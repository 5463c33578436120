// Lambda Twist P3P (Persson & Nordberg, ECCV 2018) in f32 with safeguards for single precision: the twin of
// src/hypotheses/p3p.rs (f64, same steps, whose module doc says why each is there). Functions only: kernels that
// solve P3P name this file in their `// requires:` line and must first copy a uniform the host sets to 0 into
// `p3p_opaque_bits` (see p3p_opaque). Steps: normalise the model points (shift to X1, unit RMS distance) so every
// coefficient is O(1); candidate roots γ of det(D1 + γ D2), each re-solved in the eigenframe of its estimate (where
// the near-zero eigenvalues are matrix entries, not cancellations of O(1) terms), best-conditioned first, the one
// closest to a root winning; the two lines of the degenerate conic D1 + γ D2 (plus a fan of tilted lines when D0
// is nearly rank 1 or γ is no clean root), each intersected with a second conic of the pencil through an
// orthonormal parametrisation of the line; both intersections always (a clamped near-zero discriminant gives the
// tangent point, Newton separates them); depths from the best-conditioned distance equation; Newton on the three
// distance equations; a residual check; on ill-conditioned solutions a double-f32 Newton polish on the caller's
// input; duplicates dropped. The pose is mapped back at the end (t = x_cam,0 − R·X0).

struct P3pResult {
    count: u32,
    r: array<mat3x3<f32>, 4>,
    t: array<vec3<f32>, 4>,
}

// Smallest c_ij = 1 − cos (from ½‖y_i − y_j‖², exact in f32) of two bearings still treated as distinct.
const P3P_MIN_C: f32 = 1e-10;
// Smallest sin² of the angle at X1 of a non-collinear (normalised) triplet.
const P3P_MIN_SIN2: f32 = 1e-10;
// Most negative eigenvalue ratio −σ2/σ1 still read as a (double) real line: rounding of a near-double line.
const P3P_RATIO_TOL: f32 = 0.1;
// Most negative line ∩ conic discriminant, relative to its terms, still read as a tangent point.
const P3P_DISC_TOL: f32 = 0.1;
// Newton steps on the distance equations, and the relative residual Σ|r| / Σa a solution must reach.
const P3P_NEWTON_STEPS: i32 = 12;
const P3P_MAX_RESIDUAL: f32 = 1e-4;
// Two solutions whose depths agree within this (relative) are one.
const P3P_SAME_DEPTH: f32 = 1e-4;
// Compensated Newton steps of the final polish, run only below this Hadamard ratio of the Jacobian.
const P3P_POLISH_STEPS: i32 = 3;
const P3P_POLISH_BELOW: f32 = 3e-2;
// Below this eigenvalue ratio, or with a root quality q above P3P_FAN_Q·(1 + |γ|), the lines are seeded as a fan
// (tilts P3P_FAN_TILT_SMALL and _LARGE towards e1 and e2).
const P3P_FAN_RATIO: f32 = 1e-2;
const P3P_FAN_Q: f32 = 1e-4;
const P3P_FAN_TILT_SMALL: f32 = 0.02;
const P3P_FAN_TILT_LARGE: f32 = 0.06;

fn p3p_cofactor(m: mat3x3<f32>) -> mat3x3<f32> {
    return mat3x3<f32>(cross(m[1], m[2]), cross(m[2], m[0]), cross(m[0], m[1]));
}

fn p3p_sum_mul(a: mat3x3<f32>, b: mat3x3<f32>) -> f32 {
    return dot(a[0], b[0]) + dot(a[1], b[1]) + dot(a[2], b[2]);
}

fn p3p_cbrt(x: f32) -> f32 {
    return sign(x) * pow(abs(x), 1.0 / 3.0);
}

fn p3p_finite(x: f32) -> bool {
    // NaN fails both comparisons; ±inf fails the bound.
    return abs(x) <= 3.0e38;
}

fn p3p_finite3(v: vec3<f32>) -> bool {
    return p3p_finite(v.x) && p3p_finite(v.y) && p3p_finite(v.z);
}

// Newton steps on g³ + p2 g² + p1 g + p0 from g, each kept only while |p| decreases.
fn p3p_cubic_newton(p2: f32, p1: f32, p0: f32, g_in: f32) -> f32 {
    var g = g_in;
    var fg = ((g + p2) * g + p1) * g + p0;
    for (var i = 0; i < 4; i++) {
        let df = (3.0 * g + 2.0 * p2) * g + p1;
        if df == 0.0 {
            break;
        }
        let n = g - fg / df;
        let fnew = ((n + p2) * n + p1) * n + p0;
        if !(abs(fnew) < abs(fg)) {
            break;
        }
        g = n;
        fg = fnew;
    }
    return g;
}

struct P3pRoots {
    n: i32,
    g: vec3<f32>,
}

// Candidate real roots of g³ + p2 g² + p1 g + p0, each Newton-polished: the three of the trigonometric form, or
// Cardano's real root plus the real part of its complex pair. The pair's real part is a candidate because in f32
// a real root next to a near-double pair may come out complex (or the other way round); the eigenframe re-solve
// then decides which candidate is a root.
fn p3p_cubic_candidates(p2: f32, p1: f32, p0: f32) -> P3pRoots {
    var r: P3pRoots;
    let a = p1 - p2 * p2 / 3.0;
    let b = (2.0 * p2 * p2 * p2 - 9.0 * p2 * p1) / 27.0 + p0;
    let c = b * b / 4.0 + a * a * a / 27.0;
    if c > 0.0 {
        let sc = sqrt(c);
        let hb = -0.5 * b;
        let uv = p3p_cbrt(hb + sc) + p3p_cbrt(hb - sc);
        r.n = 2;
        r.g = vec3<f32>(uv - p2 / 3.0, -0.5 * uv - p2 / 3.0, 0.0);
    } else if a < 0.0 {
        let arg = clamp(3.0 * b / (2.0 * a) * sqrt(-3.0 / a), -1.0, 1.0);
        let amp = 2.0 * sqrt(-a / 3.0);
        let th = acos(arg) / 3.0;
        r.n = 3;
        r.g = amp * cos(vec3<f32>(th, th - 2.0943951, th - 4.1887902)) - vec3<f32>(p2 / 3.0);
    } else {
        r.n = 1;
        r.g = vec3<f32>(-p2 / 3.0, 0.0, 0.0);
    }
    for (var k = 0; k < r.n; k++) {
        r.g[k] = p3p_cubic_newton(p2, p1, p0, r.g[k]);
    }
    // Best-conditioned (largest |p'|) first.
    for (var i = 0; i < r.n; i++) {
        for (var j = i + 1; j < r.n; j++) {
            let di = abs((3.0 * r.g[i] + 2.0 * p2) * r.g[i] + p1);
            let dj = abs((3.0 * r.g[j] + 2.0 * p2) * r.g[j] + p1);
            if dj > di {
                let tmp = r.g[i];
                r.g[i] = r.g[j];
                r.g[j] = tmp;
            }
        }
    }
    return r;
}

// Unit eigenvector of symmetric m for eigenvalue s: the longest cross product of two rows of M − sI.
fn p3p_eigvec(m: mat3x3<f32>, s: f32) -> vec3<f32> {
    let r0 = m[0] - vec3<f32>(s, 0.0, 0.0);
    let r1 = m[1] - vec3<f32>(0.0, s, 0.0);
    let r2 = m[2] - vec3<f32>(0.0, 0.0, s);
    let c01 = cross(r0, r1);
    let c02 = cross(r0, r2);
    let c12 = cross(r1, r2);
    var v = c01;
    var nv = dot(c01, c01);
    if dot(c02, c02) > nv {
        v = c02;
        nv = dot(c02, c02);
    }
    if dot(c12, c12) > nv {
        v = c12;
        nv = dot(c12, c12);
    }
    return v * inverseSqrt(nv);
}

struct P3pEig {
    ok: bool,
    e0: vec3<f32>,
    e1: vec3<f32>,
    s1: f32,
    s2: f32,
}

// The two non-zero eigenpairs of a singular symmetric m, largest |σ| first: σ² + p1 σ + p0 = 0 with p1 = −tr M
// and p0 the sum of principal 2×2 minors.
fn p3p_eig0(m: mat3x3<f32>) -> P3pEig {
    var r: P3pEig;
    r.ok = false;
    let p1 = -m[0][0] - m[1][1] - m[2][2];
    let p0 = -m[0][1] * m[0][1] - m[0][2] * m[0][2] - m[1][2] * m[1][2] + m[0][0] * (m[1][1] + m[2][2]) + m[1][1] * m[2][2];
    let disc = p1 * p1 / 4.0 - p0;
    if !(disc >= -1e-4 * p1 * p1) {
        return r;
    }
    var s1 = -p1 / 2.0 + sqrt(max(disc, 0.0));
    var s2 = -p1 / 2.0 - sqrt(max(disc, 0.0));
    if abs(s1) < abs(s2) {
        let tmp = s1;
        s1 = s2;
        s2 = tmp;
    }
    if !(abs(s1) > 0.0) {
        return r;
    }
    r.e0 = p3p_eigvec(m, s1);
    r.e1 = p3p_eigvec(m, s2);
    r.s1 = s1;
    r.s2 = s2;
    r.ok = p3p_finite3(r.e0) && p3p_finite3(r.e1);
    return r;
}

struct P3pFrame {
    ok: bool,
    gamma: f32,
    // |f / f'| at γ in the final eigenframe: the distance to the nearest root as Newton sees it (≈ rounding for a
    // root, large where γ sits at a local minimum of |det| that is no root).
    q: f32,
    e0: vec3<f32>,
    e1: vec3<f32>,
    ratio: f32,
}

// Re-solves det(D1 + γ D2) = 0 in the eigenframe F of the current estimate (four passes, the frame following γ):
// when D1 + γ D2 is close to rank 1 the root is ill-conditioned in the expanded cubic, while in F the small
// eigenvalues are plain matrix entries. Returns γ, the eigenvectors of the two non-zero eigenvalues (world frame),
// their ratio −σ2/σ1 and the root quality q.
fn p3p_frame_solve(d1: mat3x3<f32>, d2: mat3x3<f32>, gamma0: f32) -> P3pFrame {
    var out: P3pFrame;
    out.ok = false;
    var gamma = gamma0;
    var fr = mat3x3<f32>(vec3<f32>(1.0, 0.0, 0.0), vec3<f32>(0.0, 1.0, 0.0), vec3<f32>(0.0, 0.0, 1.0));
    var eg = p3p_eig0(d1 + gamma * d2);
    var q = 3.0e38;
    for (var outer = 0; outer < 4; outer++) {
        if !eg.ok {
            return out;
        }
        let f0 = fr * eg.e0;
        let f1 = normalize(fr * eg.e1 - dot(fr * eg.e1, f0) * f0);
        fr = mat3x3<f32>(f0, f1, cross(f0, f1));
        let ad1 = transpose(fr) * d1 * fr;
        let ad2 = transpose(fr) * d2 * fr;
        var fg = determinant(ad1 + gamma * ad2);
        var dfg = p3p_sum_mul(p3p_cofactor(ad1 + gamma * ad2), ad2);
        for (var it = 0; it < 2; it++) {
            if dfg == 0.0 {
                break;
            }
            let ng = gamma - fg / dfg;
            let nf = determinant(ad1 + ng * ad2);
            if !(abs(nf) < abs(fg)) {
                break;
            }
            gamma = ng;
            fg = nf;
            dfg = p3p_sum_mul(p3p_cofactor(ad1 + gamma * ad2), ad2);
        }
        q = select(3.0e38, abs(fg / dfg), dfg != 0.0);
        if fg == 0.0 {
            q = 0.0;
        }
        eg = p3p_eig0(ad1 + gamma * ad2);
    }
    if !eg.ok || !p3p_finite(gamma) {
        return out;
    }
    out.ok = true;
    out.gamma = gamma;
    out.q = q;
    out.e0 = fr * eg.e0;
    out.e1 = fr * eg.e1;
    out.ratio = -eg.s2 / eg.s1;
    return out;
}

// Newton on the three distance equations r_ij = (λi − λj)² + 2λiλj·c_ij − a_ij, with c_ij = 1 − y_i·y_j =
// ½‖y_i − y_j‖² computed without cancellation (λi² − 2b λiλj + λj² loses every digit in f32 for close rays),
// and the closed-form inverse of the sparse Jacobian. Returns λ and Σ|r| in w.
fn p3p_refine(l_in: vec3<f32>, a: vec3<f32>, c: vec3<f32>) -> vec4<f32> {
    var l = l_in;
    var res = 3.0e38;
    for (var it = 0; it < P3P_NEWTON_STEPS; it++) {
        let d12 = l.x - l.y;
        let d13 = l.x - l.z;
        let d23 = l.y - l.z;
        let r1 = d12 * d12 + 2.0 * l.x * l.y * c.x - a.x;
        let r2 = d13 * d13 + 2.0 * l.x * l.z * c.y - a.y;
        let r3 = d23 * d23 + 2.0 * l.y * l.z * c.z - a.z;
        res = abs(r1) + abs(r2) + abs(r3);
        if res <= 1e-7 * (a.x + a.y + a.z) {
            break;
        }
        let x11 = d12 + l.y * c.x;
        let x12 = -d12 + l.x * c.x;
        let x21 = d13 + l.z * c.y;
        let x23 = -d13 + l.x * c.y;
        let x32 = d23 + l.z * c.z;
        let x33 = -d23 + l.y * c.z;
        let det = x11 * x23 * x32 + x12 * x21 * x33;
        if det == 0.0 {
            break;
        }
        let h = 0.5 / det;
        let n = l + vec3<f32>(
            (-x23 * x32 * r1 - x12 * x33 * r2 + x12 * x23 * r3) * h,
            (-x21 * x33 * r1 + x11 * x33 * r2 - x11 * x23 * r3) * h,
            (x21 * x32 * r1 - x11 * x32 * r2 - x12 * x21 * r3) * h,
        );
        if !p3p_finite3(n) {
            break;
        }
        l = n;
    }
    let d12 = l.x - l.y;
    let d13 = l.x - l.z;
    let d23 = l.y - l.z;
    res = abs(d12 * d12 + 2.0 * l.x * l.y * c.x - a.x) + abs(d13 * d13 + 2.0 * l.x * l.z * c.y - a.y)
        + abs(d23 * d23 + 2.0 * l.y * l.z * c.z - a.z);
    return vec4<f32>(l, res);
}

// Compensated (double-f32) arithmetic for the final polish: a value is hi + lo with |lo| ≤ ½ulp(hi), lane-wise
// over vec3. Two-sum and Dekker's two-product are exact in IEEE f32 — provided the compiler neither
// re-associates nor fuses them, which lavapipe's NIR does (measured: fma not fused, two-sum wrong half the
// time). Every intermediate those identities depend on goes through `p3p_opaque`, an XOR with bits the compiler
// cannot know (a uniform the host fills with 0, copied into `p3p_opaque_bits` by each kernel calling p3p_solve).
var<private> p3p_opaque_bits: u32;

fn p3p_opaque(x: vec3<f32>) -> vec3<f32> {
    return bitcast<vec3<f32>>(bitcast<vec3<u32>>(x) ^ vec3<u32>(p3p_opaque_bits));
}

struct P3pDf3 {
    hi: vec3<f32>,
    lo: vec3<f32>,
}

fn p3p_two_sum(a: vec3<f32>, b: vec3<f32>) -> P3pDf3 {
    let s = p3p_opaque(a + b);
    let bb = p3p_opaque(s - a);
    return P3pDf3(s, (a - (s - bb)) + (b - bb));
}

fn p3p_quick_two_sum(a: vec3<f32>, b: vec3<f32>) -> P3pDf3 {
    let s = p3p_opaque(a + b);
    return P3pDf3(s, b - (s - a));
}

// Veltkamp's split into two 12-bit halves, so every partial product below is exact.
fn p3p_split(a: vec3<f32>) -> P3pDf3 {
    let c = p3p_opaque(4097.0 * a);
    let hi = c - p3p_opaque(c - a);
    return P3pDf3(hi, a - hi);
}

fn p3p_two_prod(a: vec3<f32>, b: vec3<f32>) -> P3pDf3 {
    let p = p3p_opaque(a * b);
    let sa = p3p_split(a);
    let sb = p3p_split(b);
    return P3pDf3(p, (((sa.hi * sb.hi - p) + sa.hi * sb.lo) + sa.lo * sb.hi) + sa.lo * sb.lo);
}

fn p3p_df_add(a: P3pDf3, b: P3pDf3) -> P3pDf3 {
    let s = p3p_two_sum(a.hi, b.hi);
    let t = p3p_two_sum(a.lo, b.lo);
    let u = p3p_quick_two_sum(s.hi, s.lo + t.hi);
    return p3p_quick_two_sum(u.hi, u.lo + t.lo);
}

fn p3p_df_sub(a: P3pDf3, b: P3pDf3) -> P3pDf3 {
    return p3p_df_add(a, P3pDf3(-b.hi, -b.lo));
}

fn p3p_df_mul(a: P3pDf3, b: P3pDf3) -> P3pDf3 {
    let p = p3p_two_prod(a.hi, b.hi);
    return p3p_quick_two_sum(p.hi, p.lo + (a.hi * b.lo + a.lo * b.hi));
}

struct P3pPolish {
    ok: bool,
    // Depths along the caller's (unnormalised) bearings: x_cam,i = mu_i · y_i.
    mu: vec3<f32>,
    // x_cam,0 and the differences x_cam,0 − x_cam,1, x_cam,0 − x_cam,2 (formed before rounding to f32).
    p0: vec3<f32>,
    v1: vec3<f32>,
    v2: vec3<f32>,
}

struct P3pPolishResidual {
    // r_ij = ‖μi yi − μj yj‖² − a_ij for the lanes (01, 02, 12), rounded to f32.
    r: vec3<f32>,
    // Column c: coordinate c of V_ij = μi yi − μj yj per lane (high parts), for the Jacobian.
    v: mat3x3<f32>,
}

// The polish's residuals in double-f32; ya / yb hold, per coordinate (column), the first / second bearing of each
// lane's pair, a the double-f32 ‖xi − xj‖².
fn p3p_polish_residual(mu: P3pDf3, ya: mat3x3<f32>, yb: mat3x3<f32>, a: P3pDf3) -> P3pPolishResidual {
    let z = vec3<f32>(0.0);
    let ma = P3pDf3(mu.hi.xxy, mu.lo.xxy);
    let mb = P3pDf3(mu.hi.yzz, mu.lo.yzz);
    var out: P3pPolishResidual;
    var sq = P3pDf3(z, z);
    for (var c = 0; c < 3; c++) {
        let v = p3p_df_sub(p3p_df_mul(ma, P3pDf3(ya[c], z)), p3p_df_mul(mb, P3pDf3(yb[c], z)));
        out.v[c] = v.hi;
        sq = p3p_df_add(sq, p3p_df_mul(v, v));
    }
    let rd = p3p_df_sub(sq, a);
    out.r = rd.hi + rd.lo;
    return out;
}

// Newton on ‖μi yi − μj yj‖² = ‖xi − xj‖² for the caller's f32 bearings y and model points x, every residual
// evaluated in double-f32 (lanes = the pairs 01, 02, 12), the Jacobian in f32. This is what takes the f32 path
// from ~1e-3 to the accuracy the f32 input itself allows on ill-conditioned triplets: the f32 Newton above stalls
// where the distance equations' Jacobian is near-singular, because its residuals are only good to ~1e-7.
fn p3p_polish(y0: vec3<f32>, y1: vec3<f32>, y2: vec3<f32>, x0: vec3<f32>, x1: vec3<f32>, x2: vec3<f32>, mu0: vec3<f32>) -> P3pPolish {
    var out: P3pPolish;
    out.ok = false;
    let z = vec3<f32>(0.0);
    // a_ij = ‖xi − xj‖², lanes (01, 02, 12), exact differences then compensated squares.
    let dx = p3p_two_sum(vec3<f32>(x0.x, x0.x, x1.x), -vec3<f32>(x1.x, x2.x, x2.x));
    let dy = p3p_two_sum(vec3<f32>(x0.y, x0.y, x1.y), -vec3<f32>(x1.y, x2.y, x2.y));
    let dz = p3p_two_sum(vec3<f32>(x0.z, x0.z, x1.z), -vec3<f32>(x1.z, x2.z, x2.z));
    let a = p3p_df_add(p3p_df_add(p3p_df_mul(dx, dx), p3p_df_mul(dy, dy)), p3p_df_mul(dz, dz));
    let asum = a.hi.x + a.hi.y + a.hi.z;
    // Bearings per lane: the first and second point of each pair, per coordinate.
    let ya = mat3x3<f32>(vec3<f32>(y0.x, y0.x, y1.x), vec3<f32>(y0.y, y0.y, y1.y), vec3<f32>(y0.z, y0.z, y1.z));
    let yb = mat3x3<f32>(vec3<f32>(y1.x, y2.x, y2.x), vec3<f32>(y1.y, y2.y, y2.y), vec3<f32>(y1.z, y2.z, y2.z));
    var mu = P3pDf3(mu0, z);
    for (var it = 0; it < P3P_POLISH_STEPS; it++) {
        let pr = p3p_polish_residual(mu, ya, yb, a);
        let r = pr.r;
        let vh = pr.v;
        // Rows of J: pair k's V_k = (vh[0][k], vh[1][k], vh[2][k]); ∂r_ij/∂μi = 2 V·yi, ∂r_ij/∂μj = −2 V·yj.
        let v01 = vec3<f32>(vh[0].x, vh[1].x, vh[2].x);
        let v02 = vec3<f32>(vh[0].y, vh[1].y, vh[2].y);
        let v12 = vec3<f32>(vh[0].z, vh[1].z, vh[2].z);
        let j = mat3x3<f32>(
            vec3<f32>(2.0 * dot(v01, y0), 2.0 * dot(v02, y0), 0.0),
            vec3<f32>(-2.0 * dot(v01, y1), 0.0, 2.0 * dot(v12, y1)),
            vec3<f32>(0.0, -2.0 * dot(v02, y2), -2.0 * dot(v12, y2)),
        );
        let det = dot(j[0], cross(j[1], j[2]));
        if det == 0.0 || !p3p_finite(det) {
            break;
        }
        let step = -(transpose(p3p_cofactor(j)) * r) / det;
        if !p3p_finite3(step) {
            break;
        }
        mu = p3p_df_add(mu, P3pDf3(step, z));
    }
    let r = p3p_polish_residual(mu, ya, yb, a).r;
    let res_end = abs(r.x) + abs(r.y) + abs(r.z);
    if !(res_end <= P3P_MAX_RESIDUAL * asum) || !(min(mu.hi.x, min(mu.hi.y, mu.hi.z)) > 0.0) {
        return out;
    }
    let m0 = P3pDf3(vec3<f32>(mu.hi.x), vec3<f32>(mu.lo.x));
    let m1 = P3pDf3(vec3<f32>(mu.hi.y), vec3<f32>(mu.lo.y));
    let m2 = P3pDf3(vec3<f32>(mu.hi.z), vec3<f32>(mu.lo.z));
    let p0 = p3p_df_mul(m0, P3pDf3(y0, z));
    let d1 = p3p_df_sub(p0, p3p_df_mul(m1, P3pDf3(y1, z)));
    let d2 = p3p_df_sub(p0, p3p_df_mul(m2, P3pDf3(y2, z)));
    out.mu = mu.hi + mu.lo;
    out.p0 = p0.hi + p0.lo;
    out.v1 = d1.hi + d1.lo;
    out.v2 = d2.hi + d2.lo;
    out.ok = p3p_finite3(out.p0) && p3p_finite3(out.v1) && p3p_finite3(out.v2);
    return out;
}

// Hadamard ratio |det J| / Π‖row_i(J)‖ ∈ [0, 1] of the distance equations' Jacobian at λ: 1 for orthogonal rows,
// → 0 towards the danger cylinder, where f32 Newton leaves an error of ~1e-7 / ratio and the polish is needed.
fn p3p_hadamard_ratio(l: vec3<f32>, c: vec3<f32>) -> f32 {
    let x11 = l.x - l.y + l.y * c.x;
    let x12 = l.y - l.x + l.x * c.x;
    let x21 = l.x - l.z + l.z * c.y;
    let x23 = l.z - l.x + l.x * c.y;
    let x32 = l.y - l.z + l.z * c.z;
    let x33 = l.z - l.y + l.y * c.z;
    let det = abs(x11 * x23 * x32 + x12 * x21 * x33);
    return det / (length(vec2<f32>(x11, x12)) * length(vec2<f32>(x21, x23)) * length(vec2<f32>(x32, x33)));
}

// All poses with λ_i·y_i = R·x_i + t, λ_i > 0 (at most 4); y_i are normalised here.
fn p3p_solve(y0_in: vec3<f32>, y1_in: vec3<f32>, y2_in: vec3<f32>, x0: vec3<f32>, x1: vec3<f32>, x2: vec3<f32>) -> P3pResult {
    var res: P3pResult;
    res.count = 0u;
    let ny = vec3<f32>(length(y0_in), length(y1_in), length(y2_in));
    if !(min(ny.x, min(ny.y, ny.z)) > 0.0) || !p3p_finite3(ny) || !p3p_finite3(x0 + x1 + x2) {
        return res;
    }
    let y0 = y0_in / ny.x;
    let y1 = y1_in / ny.y;
    let y2 = y2_in / ny.z;
    // Normalise the model points: shift to x0, scale to unit RMS distance.
    let e12 = x0 - x1;
    let e13 = x0 - x2;
    let e23 = x1 - x2;
    let ms = (dot(e12, e12) + dot(e13, e13) + dot(e23, e23)) / 3.0;
    if !(ms > 0.0) || !p3p_finite(ms) {
        return res;
    }
    let scale = sqrt(ms);
    let d12 = e12 / scale;
    let d13 = e13 / scale;
    let d23 = e23 / scale;
    let a12 = dot(d12, d12);
    let a13 = dot(d13, d13);
    let a23 = dot(d23, d23);
    let b12 = dot(y0, y1);
    let b13 = dot(y0, y2);
    let b23 = dot(y1, y2);

    let nx = cross(d12, d13);
    if !(a12 > 0.0 && a13 > 0.0 && a23 > 0.0) || dot(nx, nx) <= P3P_MIN_SIN2 * a12 * a13 {
        return res;
    }
    let d1 = mat3x3<f32>(
        vec3<f32>(a23, -a23 * b12, 0.0),
        vec3<f32>(-a23 * b12, a23 - a12, a12 * b23),
        vec3<f32>(0.0, a12 * b23, -a12),
    );
    let d2 = mat3x3<f32>(
        vec3<f32>(a23, 0.0, -a23 * b13),
        vec3<f32>(0.0, -a13, a13 * b23),
        vec3<f32>(-a23 * b13, a13 * b23, a23 - a13),
    );
    // det D1 = −a12 a23 (a23 s12 − a12 s23), det D2 = −a13 a23 (a23 s13 − a13 s23) with s_ij = 1 − b_ij² =
    // c_ij (2 − c_ij), c_ij = ½‖y_i − y_j‖²: no cancellation for close rays.
    let g01 = y0 - y1;
    let g02 = y0 - y2;
    let g12 = y1 - y2;
    let cv = 0.5 * vec3<f32>(dot(g01, g01), dot(g02, g02), dot(g12, g12));
    let sv = cv * (vec3<f32>(2.0) - cv);
    if min(cv.x, min(cv.y, cv.z)) < P3P_MIN_C {
        return res;
    }
    let c3 = -a13 * a23 * (a23 * sv.y - a13 * sv.z);
    let c2 = p3p_sum_mul(d1, p3p_cofactor(d2));
    let c1 = p3p_sum_mul(d2, p3p_cofactor(d1));
    let c0 = -a12 * a23 * (a23 * sv.x - a12 * sv.z);
    if !(abs(c3) > 0.0) {
        return res;
    }
    // Candidate roots re-solved in their eigenframes, best-conditioned first; the next one is tried only while
    // none is a clean root, and the one Newton calls closest to a root wins.
    let roots = p3p_cubic_candidates(c2 / c3, c1 / c3, c0 / c3);
    var fs: P3pFrame;
    fs.ok = false;
    for (var k = 0; k < roots.n; k++) {
        if fs.ok && fs.q <= P3P_FAN_Q * (1.0 + abs(fs.gamma)) {
            break;
        }
        if !p3p_finite(roots.g[k]) {
            continue;
        }
        let f = p3p_frame_solve(d1, d2, roots.g[k]);
        if f.ok && f.ratio >= -P3P_RATIO_TOL && (!fs.ok || f.q < fs.q) {
            fs = f;
        }
    }
    if !fs.ok {
        return res;
    }
    let gamma = fs.gamma;
    let e0 = fs.e0;
    let e1 = fs.e1;
    let ratio = fs.ratio;
    let s0 = sqrt(max(ratio, 0.0));
    // The second conic: the pencil member farther from D0 = D1 + γ D2.
    var k = d2;
    if abs(gamma) * sqrt(p3p_sum_mul(d2, d2)) > sqrt(p3p_sum_mul(d1, d1)) {
        k = d1;
    }
    // XX⁻¹ for XX = [d12 d13 nx] (columns): rows of the inverse are cross products over det.
    let detx = dot(d12, cross(d13, nx));
    let xx_inv = transpose(mat3x3<f32>(cross(d13, nx), cross(nx, d12), cross(d12, d13))) * (1.0 / detx);
    let av = vec3<f32>(a12, a13, a23);
    var lams: array<vec3<f32>, 4>;
    // The two lines e0 ∓ s0·e1 of the degenerate conic. When D0 is nearly rank 1 (small ratio) or γ is no clean
    // root (a near-triple root cluster that f32 cannot resolve), the lines and even e1 are uncertain while every
    // solution still lies near the plane e0·λ = 0: then a fan of lines tilted towards e1 and e2 seeds Newton, and
    // the residual check and deduplication keep only true, distinct solutions.
    var lines: array<vec3<f32>, 10>;
    lines[0] = e0 - s0 * e1;
    lines[1] = e0 + s0 * e1;
    var n_lines = select(2, 1, s0 == 0.0);
    if ratio < P3P_FAN_RATIO || fs.q > P3P_FAN_Q * (1.0 + abs(gamma)) {
        let e2 = cross(e0, e1);
        for (var j = 0; j < 2; j++) {
            let h = select(P3P_FAN_TILT_SMALL, P3P_FAN_TILT_LARGE, j == 1);
            lines[n_lines] = e0 + h * e1;
            lines[n_lines + 1] = e0 - h * e1;
            lines[n_lines + 2] = e0 + h * e2;
            lines[n_lines + 3] = e0 - h * e2;
            n_lines += 4;
        }
    }
    for (var si = 0; si < n_lines; si++) {
        // The line u·λ = 0, parametrised as λ ∝ t·p + q with p, q orthonormal and orthogonal to u.
        let u = normalize(lines[si]);
        var axis = vec3<f32>(1.0, 0.0, 0.0);
        if abs(u.y) <= abs(u.x) && abs(u.y) <= abs(u.z) {
            axis = vec3<f32>(0.0, 1.0, 0.0);
        } else if abs(u.z) <= abs(u.x) && abs(u.z) <= abs(u.y) {
            axis = vec3<f32>(0.0, 0.0, 1.0);
        }
        let p = normalize(cross(u, axis));
        let q = cross(u, p);
        // (t p + q)ᵀ K (t p + q) = A t² + 2B t + C = 0.
        let qa = dot(p, k * p);
        let qb = dot(p, k * q);
        let qc = dot(q, k * q);
        let disc = qb * qb - qa * qc;
        if !(disc >= -P3P_DISC_TOL * (qb * qb + abs(qa * qc))) {
            continue;
        }
        let r1 = -(qb + select(-1.0, 1.0, qb >= 0.0) * sqrt(max(disc, 0.0)));
        if r1 == 0.0 {
            continue;
        }
        for (var ti = 0; ti < 2; ti++) {
            // Roots t = r1/A, C/r1 (or, when |C| > |A|, 1/t = r1/C, A/r1) without cancellation.
            var d: vec3<f32>;
            if abs(qa) >= abs(qc) {
                d = select(qc / r1, r1 / qa, ti == 0) * p + q;
            } else {
                d = p + select(qa / r1, r1 / qc, ti == 0) * q;
            }
            if !p3p_finite3(d) {
                continue;
            }
            // Depth scale from the distance equation with the largest a_ij.
            var qd = (d.x - d.y) * (d.x - d.y) + 2.0 * d.x * d.y * cv.x;
            var ad = a12;
            if a13 > ad {
                qd = (d.x - d.z) * (d.x - d.z) + 2.0 * d.x * d.z * cv.y;
                ad = a13;
            }
            if a23 > ad {
                qd = (d.y - d.z) * (d.y - d.z) + 2.0 * d.y * d.z * cv.z;
                ad = a23;
            }
            if !(qd > 0.0) {
                continue;
            }
            var l = d * sqrt(ad / qd);
            if l.x + l.y + l.z < 0.0 {
                l = -l;
            }
            if !(l.x >= 0.0 && l.y >= 0.0 && l.z >= 0.0) || !p3p_finite3(l) {
                continue;
            }
            let lr = p3p_refine(l, av, cv);
            l = lr.xyz;
            if !(l.x > 0.0 && l.y > 0.0 && l.z > 0.0) || !(lr.w <= P3P_MAX_RESIDUAL * (a12 + a13 + a23)) {
                continue;
            }
            // The compensated polish on the caller's input; the f32 solution stands if it fails.
            var v1 = y0 * l.x - y1 * l.y;
            var v2 = y0 * l.x - y2 * l.z;
            var p0 = scale * (y0 * l.x);
            var pol: P3pPolish;
            pol.ok = false;
            if p3p_hadamard_ratio(l, cv) < P3P_POLISH_BELOW {
                pol = p3p_polish(y0_in, y1_in, y2_in, x0, x1, x2, l * scale / ny);
            }
            if pol.ok {
                l = pol.mu * ny / scale;
                v1 = pol.v1 / scale;
                v2 = pol.v2 / scale;
                p0 = pol.p0;
            }
            var dup = false;
            for (var j = 0u; j < res.count; j++) {
                let dl = abs(lams[j] - l);
                if max(dl.x, max(dl.y, dl.z)) <= P3P_SAME_DEPTH * max(l.x, max(l.y, l.z)) {
                    dup = true;
                }
            }
            if dup || res.count >= 4u {
                continue;
            }
            let r = mat3x3<f32>(v1, v2, cross(v1, v2)) * xx_inv;
            // Back to the caller's units: t = x_cam,0 − R·x0.
            let t = p0 - r * x0;
            if p3p_finite3(r[0] + r[1] + r[2] + t) {
                lams[res.count] = l;
                res.r[res.count] = r;
                res.t[res.count] = t;
                res.count += 1u;
            }
        }
    }
    return res;
}
