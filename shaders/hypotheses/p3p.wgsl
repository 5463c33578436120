// Lambda Twist P3P (Persson & Nordberg, ECCV 2018) in f32 with safeguards for single precision: the twin of
// src/hypotheses/p3p.rs (f64, same steps). Functions only: kernels that solve P3P name this file in their
// `// requires:` line. Steps: normalise the model points (shift to X1, unit RMS distance) so every coefficient is
// O(1); the best-conditioned real root γ of det(D1 + γ D2), re-solved in the eigenframe of its estimate
// (where the near-zero eigenvalues are matrix entries, not cancellations of O(1) terms); the two lines of the
// degenerate conic D1 + γ D2, each intersected with a second conic of the pencil through an orthonormal
// parametrisation of the line (no division by a small line coefficient); both intersections always (a clamped
// near-zero discriminant gives the tangent point, Newton separates them); depths from the best-conditioned
// distance equation; Newton on the three distance equations; a residual check rejects unconverged candidates
// and duplicates are dropped. The pose is mapped back at the end (t = s·t' − R·X1).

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

// The best-conditioned real root (largest |p'|) of g³ + p2 g² + p1 g + p0: Cardano for one real root, the
// trigonometric form for three; then Newton steps kept only while |p| decreases.
fn p3p_cubic_root(p2: f32, p1: f32, p0: f32) -> f32 {
    let a = p1 - p2 * p2 / 3.0;
    let b = (2.0 * p2 * p2 * p2 - 9.0 * p2 * p1) / 27.0 + p0;
    let c = b * b / 4.0 + a * a * a / 27.0;
    var g = -p2 / 3.0;
    if c > 0.0 {
        let sc = sqrt(c);
        let hb = -0.5 * b;
        g = p3p_cbrt(hb + sc) + p3p_cbrt(hb - sc) - p2 / 3.0;
    } else if a < 0.0 {
        let arg = clamp(3.0 * b / (2.0 * a) * sqrt(-3.0 / a), -1.0, 1.0);
        let amp = 2.0 * sqrt(-a / 3.0);
        let th = acos(arg) / 3.0;
        var best = -1.0;
        for (var k = 0; k < 3; k++) {
            let r = amp * cos(th - 2.0943951 * f32(k)) - p2 / 3.0;
            let d = abs((3.0 * r + 2.0 * p2) * r + p1);
            if d > best {
                best = d;
                g = r;
            }
        }
    }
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
    var gamma = p3p_cubic_root(c2 / c3, c1 / c3, c0 / c3);
    if !p3p_finite(gamma) {
        return res;
    }
    // Re-solve det(D1 + γ D2) = 0 in the eigenframe F of the current estimate (four times, the frame following γ).
    var fr = mat3x3<f32>(vec3<f32>(1.0, 0.0, 0.0), vec3<f32>(0.0, 1.0, 0.0), vec3<f32>(0.0, 0.0, 1.0));
    var eg = p3p_eig0(d1 + gamma * d2);
    for (var outer = 0; outer < 4; outer++) {
        if !eg.ok {
            return res;
        }
        let f0 = fr * eg.e0;
        let f1 = normalize(fr * eg.e1 - dot(fr * eg.e1, f0) * f0);
        fr = mat3x3<f32>(f0, f1, cross(f0, f1));
        let ad1 = transpose(fr) * d1 * fr;
        let ad2 = transpose(fr) * d2 * fr;
        var fg = determinant(ad1 + gamma * ad2);
        for (var it = 0; it < 2; it++) {
            let dfg = p3p_sum_mul(p3p_cofactor(ad1 + gamma * ad2), ad2);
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
        }
        eg = p3p_eig0(ad1 + gamma * ad2);
    }
    if !eg.ok {
        return res;
    }
    let e0 = fr * eg.e0;
    let e1 = fr * eg.e1;
    let ratio = -eg.s2 / eg.s1;
    if !(ratio >= -P3P_RATIO_TOL) {
        return res;
    }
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
    var n_lines = 2;
    if s0 == 0.0 {
        n_lines = 1;
    }
    for (var si = 0; si < n_lines; si++) {
        let s = select(-s0, s0, si == 0);
        // The line u·λ = 0, parametrised as λ ∝ t·p + q with p, q orthonormal and orthogonal to u.
        let u = normalize(e0 - s * e1);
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
            let v1 = y0 * l.x - y1 * l.y;
            let v2 = y0 * l.x - y2 * l.z;
            let r = mat3x3<f32>(v1, v2, cross(v1, v2)) * xx_inv;
            // Back to the caller's units: t = s·t' − R·x0 with t' = λ1'·y0 (the shifted x0 is the origin).
            let t = scale * (y0 * l.x) - r * x0;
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
