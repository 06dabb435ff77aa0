// In-page measurement of the per-frame update cost on a synthetic face of any size:
// decode a q16 payload, positions = neutral + delta over the changed range, recompute normals.
// Used by tests/browser (which prints the figures) and from the console:
//   await __facecast.bench({vertices: 10000, frames: 200})

import { DeltaDecoder } from './delta_codec.js';
import { FaceModel } from './viewer.js';

/** A (rows × cols) grid bent into a half-cylinder: a stand-in face with V = rows·cols. */
export function syntheticFace(vertexCount) {
  const cols = Math.max(2, Math.round(Math.sqrt(vertexCount)));
  const rows = Math.max(2, Math.ceil(vertexCount / cols));
  const V = rows * cols;
  const positions = new Float32Array(V * 3);
  for (let r = 0; r < rows; r += 1) {
    for (let c = 0; c < cols; c += 1) {
      const a = Math.PI * (c / (cols - 1) - 0.5);
      const i = (r * cols + c) * 3;
      positions[i] = 8 * Math.sin(a);
      positions[i + 1] = 20 * (r / (rows - 1) - 0.5);
      positions[i + 2] = 8 * Math.cos(a);
    }
  }
  const indices = new Uint32Array((rows - 1) * (cols - 1) * 6);
  let k = 0;
  for (let r = 0; r < rows - 1; r += 1) {
    for (let c = 0; c < cols - 1; c += 1) {
      const v = r * cols + c;
      indices.set([v, v + 1, v + cols, v + 1, v + cols + 1, v + cols], k);
      k += 6;
    }
  }
  return { positions, indices };
}

/** q16 payloads (planar int16) of a smooth travelling bump, one per frame. */
function q16Frames(positions, frames, step) {
  const V = positions.length / 3;
  const out = [];
  for (let f = 0; f < frames; f += 1) {
    const codes = new Int16Array(V * 3);
    const phase = (2 * Math.PI * f) / frames;
    for (let v = 0; v < V; v += 1) {
      const y = positions[v * 3 + 1];
      const amp = 0.5 * Math.exp(-(((y - 6 * Math.sin(phase)) / 4) ** 2));
      codes[v] = Math.round((amp * 0.3) / step);
      codes[V + v] = Math.round((-amp) / step);
      codes[2 * V + v] = Math.round((amp * 0.5) / step);
    }
    out.push(new Uint8Array(codes.buffer));
  }
  return out;
}

function median(xs) {
  const s = xs.slice().sort((a, b) => a - b);
  const m = s.length >> 1;
  return s.length % 2 ? s[m] : (s[m - 1] + s[m]) / 2;
}

/**
 * @param {{vertices?: number, frames?: number, warmup?: number}} options
 * @returns {Promise<object>} ms per frame: mean and median of the update (decode + apply +
 *   normals), and the medians of the parts
 */
export async function benchUpdate({ vertices = 10000, frames = 200, warmup = 20 } = {}) {
  const geometry = syntheticFace(vertices);
  const face = new FaceModel(geometry);
  const step = 1e-3;
  const decoder = new DeltaDecoder(face.vertexCount, step);
  const payloads = q16Frames(geometry.positions, 60, step);
  const total = [];
  const decode = [];
  const apply = [];
  const normals = [];
  let loopStart = 0;
  for (let f = 0; f < warmup + frames; f += 1) {
    if (f === warmup) loopStart = performance.now();
    const payload = payloads[f % payloads.length];
    const t0 = performance.now();
    const deltas = decoder.decode('q16', payload);
    const t1 = performance.now();
    face.applyDeltas(deltas);
    const t2 = performance.now();
    face.flush(); // normals + update ranges (the GPU upload itself happens in render)
    const t3 = performance.now();
    if (f >= warmup) {
      total.push(t3 - t0);
      decode.push(t1 - t0);
      apply.push(t2 - t1);
      normals.push(t3 - t2);
    }
  }
  // performance.now() is coarsened (≈0.1 ms) without cross-origin isolation, so the mean over
  // the whole loop is the sharper figure; each part is also timed alone over `frames` calls.
  const meanMs = (performance.now() - loopStart) / frames;
  const timeLoop = (fn) => {
    const t0 = performance.now();
    for (let f = 0; f < frames; f += 1) fn(f);
    return (performance.now() - t0) / frames;
  };
  const decoded = payloads.map((p) => Float32Array.from(decoder.decode('q16', p)));
  const parts = {
    decodeMeanMs: timeLoop((f) => decoder.decode('q16', payloads[f % payloads.length])),
    applyMeanMs: timeLoop((f) => face.applyDeltas(decoded[f % decoded.length])),
    normalsMeanMs: timeLoop(() => {
      face.dirtyStart = 0; // as if every vertex moved
      face.dirtyEnd = face.position.array.length;
      face.normalsStale = true;
      face.flush();
    }),
  };
  face.dispose();
  return {
    meanMs,
    ...parts,
    vertices: face.vertexCount,
    triangles: geometry.indices.length / 3,
    frames,
    medianMs: median(total),
    p90Ms: total.slice().sort((a, b) => a - b)[Math.floor(0.9 * total.length)],
    decodeMs: median(decode),
    applyMs: median(apply),
    normalsMs: median(normals),
  };
}
