// Least-squares rigid / similarity fit of two 3-D point sets (Kabsch–Umeyama), in plain JS.
//
// The Python tracker (client/tracking/headmotion.py) takes the SVD of the 3×3 cross-covariance.
// Here the same optimum comes from Horn's quaternion method: the rotation maximising
// Σ bᵢ·(R aᵢ) is the eigenvector of a symmetric 4×4 matrix with the largest eigenvalue, and
// that eigenvalue equals Σ sᵢdᵢ of the SVD route, so Umeyama's scale is λmax / Σ|aᵢ|².
// A cyclic Jacobi sweep diagonalises the 4×4 exactly enough (≤ 1e-15 off-diagonal) and is
// deterministic, which the golden-vector test relies on.

export const MIN_SIN = Math.sin((5 * Math.PI) / 180);

/** Eigen-decomposition of a symmetric 4×4 (row-major Float64Array(16)) by cyclic Jacobi. */
export function jacobiEigen4(m) {
  const a = Float64Array.from(m);
  const v = new Float64Array(16);
  for (let i = 0; i < 4; i += 1) v[i * 4 + i] = 1;
  for (let sweep = 0; sweep < 64; sweep += 1) {
    let off = 0;
    for (let p = 0; p < 4; p += 1) for (let q = p + 1; q < 4; q += 1) off += a[p * 4 + q] ** 2;
    if (off < 1e-30) break;
    for (let p = 0; p < 3; p += 1) {
      for (let q = p + 1; q < 4; q += 1) {
        const apq = a[p * 4 + q];
        if (Math.abs(apq) < 1e-300) continue;
        const theta = (a[q * 4 + q] - a[p * 4 + p]) / (2 * apq);
        const t = Math.sign(theta || 1) / (Math.abs(theta) + Math.sqrt(theta * theta + 1));
        const c = 1 / Math.sqrt(t * t + 1);
        const s = t * c;
        for (let k = 0; k < 4; k += 1) {
          const akp = a[k * 4 + p];
          const akq = a[k * 4 + q];
          a[k * 4 + p] = c * akp - s * akq;
          a[k * 4 + q] = s * akp + c * akq;
        }
        for (let k = 0; k < 4; k += 1) {
          const apk = a[p * 4 + k];
          const aqk = a[q * 4 + k];
          a[p * 4 + k] = c * apk - s * aqk;
          a[q * 4 + k] = s * apk + c * aqk;
        }
        for (let k = 0; k < 4; k += 1) {
          const vkp = v[k * 4 + p];
          const vkq = v[k * 4 + q];
          v[k * 4 + p] = c * vkp - s * vkq;
          v[k * 4 + q] = s * vkp + c * vkq;
        }
      }
    }
  }
  const values = [a[0], a[5], a[10], a[15]];
  return { values, vectors: v }; // column j of `vectors` belongs to values[j]
}

/** Second / first singular value of the centred (N×3) set: how far it is from a line. */
export function spreadSine(points) {
  const n = points.length;
  let cx = 0, cy = 0, cz = 0;
  for (const [x, y, z] of points) { cx += x; cy += y; cz += z; }
  cx /= n; cy /= n; cz /= n;
  const c = new Float64Array(16); // 3×3 scatter embedded in a 4×4 for the Jacobi routine
  for (const [x0, y0, z0] of points) {
    const d = [x0 - cx, y0 - cy, z0 - cz];
    for (let i = 0; i < 3; i += 1) for (let j = 0; j < 3; j += 1) c[i * 4 + j] += d[i] * d[j];
  }
  const ev = jacobiEigen4(c).values.slice(0, 3).map((x) => Math.max(0, x)).sort((a, b) => b - a);
  return ev[0] > 0 ? Math.sqrt(ev[1] / ev[0]) : 0;
}

/**
 * Pose mapping `neutral` onto `current`: current ≈ s·R·neutral + t.
 * @param {number[][]} neutral N×3
 * @param {number[][]} current N×3, same N ≥ 3
 * @param {boolean} withScale fit the similarity scale (image-space landmarks)
 * @returns {{R: Float64Array, t: number[], s: number}} R row-major 3×3
 * @throws {Error} when the points cannot fix a rotation (too few, or collinear within 5°)
 */
export function fitKabsch(neutral, current, withScale = false) {
  const n = neutral.length;
  if (n < 3 || current.length !== n) throw new Error(`need ≥ 3 matching head points, got ${n}`);
  if (spreadSine(neutral) < MIN_SIN || spreadSine(current) < MIN_SIN) {
    throw new Error('head points are (nearly) collinear');
  }
  const ca = [0, 0, 0];
  const cb = [0, 0, 0];
  for (let i = 0; i < n; i += 1) {
    for (let k = 0; k < 3; k += 1) {
      ca[k] += neutral[i][k] / n;
      cb[k] += current[i][k] / n;
    }
  }
  // S = Σ a0ᵢ b0ᵢᵀ and Σ|a0ᵢ|²
  const S = new Float64Array(9);
  let normA = 0;
  for (let i = 0; i < n; i += 1) {
    const a0 = [neutral[i][0] - ca[0], neutral[i][1] - ca[1], neutral[i][2] - ca[2]];
    const b0 = [current[i][0] - cb[0], current[i][1] - cb[1], current[i][2] - cb[2]];
    normA += a0[0] ** 2 + a0[1] ** 2 + a0[2] ** 2;
    for (let r = 0; r < 3; r += 1) for (let c = 0; c < 3; c += 1) S[r * 3 + c] += a0[r] * b0[c];
  }
  const [sxx, sxy, sxz, syx, syy, syz, szx, szy, szz] = S;
  const N = Float64Array.of(
    sxx + syy + szz, syz - szy, szx - sxz, sxy - syx,
    syz - szy, sxx - syy - szz, sxy + syx, szx + sxz,
    szx - sxz, sxy + syx, -sxx + syy - szz, syz + szy,
    sxy - syx, szx + sxz, syz + szy, -sxx - syy + szz,
  );
  const { values, vectors } = jacobiEigen4(N);
  let best = 0;
  for (let j = 1; j < 4; j += 1) if (values[j] > values[best]) best = j;
  let [w, x, y, z] = [vectors[best], vectors[4 + best], vectors[8 + best], vectors[12 + best]];
  const qn = Math.hypot(w, x, y, z);
  w /= qn; x /= qn; y /= qn; z /= qn;
  const R = Float64Array.of(
    w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y),
    2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x),
    2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z,
  );
  const s = withScale ? values[best] / normA : 1;
  const t = [0, 1, 2].map((r) => cb[r] - s * (R[r * 3] * ca[0] + R[r * 3 + 1] * ca[1] + R[r * 3 + 2] * ca[2]));
  return { R, t, s };
}

/** The current-frame point `p` taken back to the neutral head pose: Rᵀ(p − t)/s. */
export function undoPose(pose, p) {
  const { R, t, s } = pose;
  const d0 = p[0] - t[0], d1 = p[1] - t[1], d2 = p[2] - t[2];
  return [
    (R[0] * d0 + R[3] * d1 + R[6] * d2) / s,
    (R[1] * d0 + R[4] * d1 + R[7] * d2) / s,
    (R[2] * d0 + R[5] * d1 + R[8] * d2) / s,
  ];
}
