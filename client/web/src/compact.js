// Compact mode: the page deforms the face itself from FAP frames, with the sparse operator the
// server sends once (protocol v1 "operator"; see CompactOperator in protocol/compact_operator.py):
//
//   f = low-level FAPs + FAP 1/2 profiles (visemes, expressions), unidirectional FAPs >= 0
//   fp = (A @ f).reshape(K, 3)                      feature-point displacements, mesh units
//   d[v] = sum_j weights[v, j] * fp[indices[v, j]]  ELL rows, width W, weights (V,W) or (V,W,3)
//   then each rigid part turns about its pivot, rotation by rotation, in order, and then
//   shifts (an eyeball's thrust): the eyeball turns about its own moved centre, pivot + shift.
//
// All buffers are allocated in the constructor; deformInto() allocates nothing.

const AU_RADIANS = 1e-5;
const NUM_FAPS = 68;
const BLEND_MAX = 63;

function asView(bytes, Type) {
  if (bytes instanceof Type) return bytes; // protocol.js already typed it
  // msgpack hands out Uint8Array views that may not be aligned for a Float32Array/Uint32Array.
  const u8 = bytes instanceof Uint8Array ? bytes : new Uint8Array(bytes);
  if (u8.byteOffset % Type.BYTES_PER_ELEMENT === 0) {
    return new Type(u8.buffer, u8.byteOffset, u8.byteLength / Type.BYTES_PER_ELEMENT);
  }
  return new Type(u8.slice().buffer);
}

export class CompactDeformer {
  /**
   * @param {object} op the "operator" message as protocol.js decodes it:
   *   vertices V, feature_points K, ell_shape [V, W], indices (V*W Uint8Array),
   *   weights_shape [V, W] or [V, W, 3], weights (Float32Array), A (3K*68 Float32Array,
   *   row-major), rigid [{name, vertices: Uint32Array, pivot: [x, y, z],
   *   rot: [[fap, axis, sign], ...], shift: [[fap, axis, sign, unit], ...] (optional)}]
   *   (raw wire maps with `v` bytes are accepted too);
   *   optional unidirectional (68 Uint8Array flags), visemes (15*68) and expressions (7*68)
   *   Float32Array profiles, row-major (PROTOCOL.md section 7, steps 2 and 3)
   * @param {Float32Array} neutral (V*3) neutral positions (needed for the rigid rotations)
   */
  constructor(op, neutral) {
    const V = op.vertices;
    const K = op.feature_points;
    const [ellRows, W] = op.ell_shape;
    if (ellRows !== V) throw new RangeError(`operator ELL has ${ellRows} rows for ${V} vertices`);
    if (neutral.length !== V * 3) {
      throw new RangeError(`operator is for ${V} vertices, the loaded face has ${neutral.length / 3}`);
    }
    this.V = V;
    this.K = K;
    this.W = W;
    this.indices = asView(op.indices, Uint8Array);
    this.weights = asView(op.weights, Float32Array);
    this.perAxis = op.weights_shape.length === 3;
    this.A = asView(op.A, Float32Array);
    if (this.indices.length !== V * W) throw new RangeError('operator indices size mismatch');
    if (this.weights.length !== V * W * (this.perAxis ? 3 : 1)) {
      throw new RangeError('operator weights size mismatch');
    }
    if (this.A.length !== 3 * K * NUM_FAPS) throw new RangeError('operator A size mismatch');
    // Columns of A that are entirely zero never contribute: skipping them makes A @ f cheap.
    const used = [];
    for (let c = 0; c < NUM_FAPS; c += 1) {
      for (let r = 0; r < 3 * K; r += 1) {
        if (this.A[r * NUM_FAPS + c] !== 0) {
          used.push(c);
          break;
        }
      }
    }
    this.usedColumns = Int32Array.from(used);
    this.neutral = neutral;
    this.fp = new Float32Array(3 * K);
    this.values = new Float32Array(NUM_FAPS);
    this.visemes = op.visemes ? asView(op.visemes, Float32Array) : null;
    this.expressions = op.expressions ? asView(op.expressions, Float32Array) : null;
    if (this.visemes && this.visemes.length !== 15 * NUM_FAPS) {
      throw new RangeError('operator visemes size mismatch');
    }
    if (this.expressions && this.expressions.length !== 7 * NUM_FAPS) {
      throw new RangeError('operator expressions size mismatch');
    }
    const flags = op.unidirectional ? asView(op.unidirectional, Uint8Array) : null;
    if (flags && flags.length !== NUM_FAPS) throw new RangeError('operator unidirectional size mismatch');
    this.clamped = flags ? Int32Array.from(Array.from(flags).flatMap((f, i) => (f ? [i] : []))) : new Int32Array(0);
    this.rigid = (op.rigid || []).map((part) => ({
      name: part.name,
      vertices: asView(part.vertices ?? part.v, Uint32Array),
      pivot: Float64Array.from(part.pivot),
      rotations: part.rot.map(([fap, axis, sign]) => ({ index: fap - 1, axis, sign })),
      shifts: (part.shift || []).map(([fap, axis, sign, unit]) => ({ index: fap - 1, axis, scale: sign * unit })),
    }));
  }

  /**
   * Vertex displacements for one FAP frame.
   * @param {Map<number, number>|Object<string, number>} faps {FAP number (3..68): value}
   * @param {Float32Array} out (V*3) written in full
   * @param {number[]|null} vis the frame's FAP 1 `[select1, select2, blend, define]`, if any
   * @param {number[]|null} exp the frame's FAP 2 `[select1, intensity1, select2, intensity2,
   *   init_face, define]`, if any
   */
  deformInto(faps, out, vis = null, exp = null) {
    const values = this.values;
    values.fill(0);
    const entries = faps instanceof Map ? faps.entries() : Object.entries(faps);
    for (const [key, value] of entries) {
      const n = Number(key);
      if (n >= 3 && n <= NUM_FAPS) values[n - 1] = value;
    }
    // The server relays frames as the source sent them: the high-level FAPs are folded here,
    // with this face's profiles, before the clamp (PROTOCOL.md section 7).
    if (vis && this.visemes) {
      const a = vis[2] / BLEND_MAX;
      this.addProfile(this.visemes, vis[0], a);
      this.addProfile(this.visemes, vis[1], 1 - a);
    }
    if (exp && this.expressions) {
      this.addProfile(this.expressions, exp[0], exp[1] / BLEND_MAX);
      this.addProfile(this.expressions, exp[2], exp[3] / BLEND_MAX);
    }
    for (let u = 0; u < this.clamped.length; u += 1) {
      const i = this.clamped[u];
      if (values[i] < 0) values[i] = 0;
    }
    const { A, fp, K, W, V, indices, weights, perAxis, usedColumns } = this;
    for (let r = 0; r < 3 * K; r += 1) {
      let s = 0;
      const row = r * NUM_FAPS;
      for (let u = 0; u < usedColumns.length; u += 1) {
        const c = usedColumns[u];
        s += A[row + c] * values[c];
      }
      fp[r] = s;
    }
    for (let v = 0; v < V; v += 1) {
      let x = 0, y = 0, z = 0;
      const base = v * W;
      for (let j = 0; j < W; j += 1) {
        const k = indices[base + j] * 3;
        if (perAxis) {
          const w = (base + j) * 3;
          x += weights[w] * fp[k];
          y += weights[w + 1] * fp[k + 1];
          z += weights[w + 2] * fp[k + 2];
        } else {
          const w = weights[base + j];
          if (w === 0) continue;
          x += w * fp[k];
          y += w * fp[k + 1];
          z += w * fp[k + 2];
        }
      }
      const o = v * 3;
      out[o] = x;
      out[o + 1] = y;
      out[o + 2] = z;
    }
    for (const part of this.rigid) {
      // Turn, then thrust (PROTOCOL.md section 7): thrusting first would swing the eyeball's
      // centre sideways by thrust × sin(yaw).
      this.rotatePart(part, out);
      this.shiftPart(part, out);
    }
  }

  shiftPart(part, out) {
    for (const { index, axis, scale } of part.shifts) {
      const step = scale * this.values[index];
      if (step === 0) continue;
      const verts = part.vertices;
      for (let i = 0; i < verts.length; i += 1) out[verts[i] * 3 + axis] += step;
    }
  }

  addProfile(profiles, select, scale) {
    if (scale === 0) return;
    const values = this.values;
    const row = select * NUM_FAPS;
    // FAP 1/2 themselves (indices 0, 1) carry no displacement of their own
    for (let i = 2; i < NUM_FAPS; i += 1) values[i] += scale * profiles[row + i];
  }

  rotatePart(part, out) {
    const { neutral } = this;
    const [px, py, pz] = part.pivot;
    for (const { index, axis, sign } of part.rotations) {
      const angle = sign * this.values[index] * AU_RADIANS;
      if (angle === 0) continue;
      const c = Math.cos(angle);
      const s = Math.sin(angle);
      const verts = part.vertices;
      for (let i = 0; i < verts.length; i += 1) {
        const o = verts[i] * 3;
        // Rotate the displaced point about the pivot; store the result as a displacement again.
        let x = neutral[o] + out[o] - px;
        let y = neutral[o + 1] + out[o + 1] - py;
        let z = neutral[o + 2] + out[o + 2] - pz;
        if (axis === 0) {
          const ny = c * y - s * z;
          z = s * y + c * z;
          y = ny;
        } else if (axis === 1) {
          const nx = c * x + s * z;
          z = -s * x + c * z;
          x = nx;
        } else {
          const nx = c * x - s * y;
          y = s * x + c * y;
          x = nx;
        }
        out[o] = x + px - neutral[o];
        out[o + 1] = y + py - neutral[o + 1];
        out[o + 2] = z + pz - neutral[o + 2];
      }
    }
  }
}
