// The in-page capture math against the Python tracker's golden vectors
// (tests/vectors/tracking/, written by tests/browser/test_tracking_vectors.py).
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { readFileSync } from 'node:fs';

import { FapTracker, toFaceAxes } from '../src/capture/fapmath.js';
import { fitKabsch, undoPose } from '../src/capture/kabsch.js';

const json = (rel) => JSON.parse(readFileSync(new URL(rel, import.meta.url)));
const table = json('../src/fap_table.json');
const map = json('../src/capture/mediapipe_map.json');
const vectors = json('../../../tests/vectors/tracking/mediapipe_single_face.json');

/** A MediaPipe-shaped frame: `landmark_count` entries, only the recorded ones filled. */
function frame(k) {
  const out = new Array(vectors.landmark_count).fill(null);
  vectors.landmark_indices.forEach((idx, j) => {
    const [x, y, z] = vectors.landmarks[k][j];
    out[idx] = { x, y, z };
  });
  return out;
}

test('FAPU0 of the neutral frame match the Python tracker', () => {
  const tracker = new FapTracker(table, map);
  const fapu0 = tracker.setNeutral(frame(vectors.neutral), vectors.width, vectors.height);
  assert.deepEqual(Object.keys(fapu0).sort(), Object.keys(vectors.fapu0).sort());
  for (const [unit, value] of Object.entries(vectors.fapu0)) {
    assert.ok(Math.abs(fapu0[unit] - value) < 1e-9, `${unit}0 ${fapu0[unit]} vs Python ${value}`);
  }
  assert.deepEqual(tracker.produced, vectors.produced);
});

test('every frame gives the Python FAPs (head pose, compensation, FAPU, clamps)', () => {
  const tracker = new FapTracker(table, map);
  tracker.setNeutral(frame(vectors.neutral), vectors.width, vectors.height);
  let worst = 0;
  vectors.faps.forEach((expected, k) => {
    const got = tracker.faps(frame(k), vectors.width, vectors.height);
    for (const [n, value] of Object.entries(expected)) {
      // The Python frames are float32 (FapFrame.values): allow its rounding, 2^-24 relative.
      const err = Math.abs(got.get(Number(n)) - value) / (1e-3 + Math.abs(value));
      worst = Math.max(worst, err);
      assert.ok(err < 1e-6, `frame ${k} FAP ${n}: JS ${got.get(Number(n))}, Python ${value}`);
    }
    assert.equal(got.size, Object.keys(expected).length);
  });
  assert.ok(worst < 1e-6);
});

test('the neutral frame gives zero FAPs; an open mouth gives the lips apart', () => {
  const tracker = new FapTracker(table, map);
  tracker.setNeutral(frame(vectors.neutral), vectors.width, vectors.height);
  const still = tracker.faps(frame(vectors.neutral), vectors.width, vectors.height);
  for (const [n, v] of still) assert.ok(Math.abs(v) < 1e-6, `FAP ${n} = ${v} on the neutral frame`);
  const open = vectors.faps.map((f) => -(f['4'] + f['5']));
  const k = open.indexOf(Math.max(...open));
  const got = tracker.faps(frame(k), vectors.width, vectors.height);
  assert.ok(-(got.get(4) + got.get(5)) > 300);
});

test('Kabsch with scale recovers a similarity transform, and refuses collinear points', () => {
  const pts = [[0, 0, 0], [3, 0, 0], [0, 2, 0], [0, 0, 1], [1, 2, 3]];
  const a = 0.4;
  const c = Math.cos(a);
  const s = Math.sin(a);
  const cur = pts.map(([x, y, z]) => [2 * (c * x + s * z) + 5, 2 * y - 1, 2 * (-s * x + c * z) + 0.5]);
  const pose = fitKabsch(pts, cur, true);
  assert.ok(Math.abs(pose.s - 2) < 1e-12);
  const back = undoPose(pose, cur[4]);
  back.forEach((v, i) => assert.ok(Math.abs(v - pts[4][i]) < 1e-9));
  assert.throws(() => fitKabsch([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0, 0, 0], [1, 0, 0], [2, 0, 0]]), /collinear/);
});

test("camera axes: image right is the face's left, image down is face down", () => {
  assert.deepEqual(toFaceAxes({ x: 0.5, y: 0.25, z: -0.1 }, 640, 360), [320, -90, 64]);
});

// The model fit (docs/TRACKING.md §10): all 478 landmarks, the calibrated semantics.
const model = json('../src/capture/capture_model.json');
const modelVectors = json('../../../tests/vectors/tracking/mediapipe_single_face_model.json');
const raw = Buffer.from(modelVectors.landmarks_f32, 'base64');
const f32 = new Float32Array(raw.buffer, raw.byteOffset, raw.byteLength / 4);

/** Frame k of the model vectors as MediaPipe gives it: {x, y, z} per landmark. */
function modelFrame(k) {
  const n = modelVectors.landmark_count;
  return Array.from({ length: n }, (_, i) => {
    const o = (k * n + i) * 3;
    return { x: f32[o], y: f32[o + 1], z: f32[o + 2] };
  });
}

let worstModel = 0;
test('the model fit gives the Python FAPs on every frame (calibrated semantics)', () => {
  const tracker = new FapTracker(table, map, { model, semantics: modelVectors.semantics });
  const fapu0 = tracker.setNeutral(modelFrame(modelVectors.neutral), modelVectors.width, modelVectors.height);
  for (const [unit, value] of Object.entries(modelVectors.fapu0)) {
    assert.ok(Math.abs(fapu0[unit] - value) < 1e-9, `${unit}0 ${fapu0[unit]} vs Python ${value}`);
  }
  assert.deepEqual(tracker.produced, modelVectors.produced);
  modelVectors.faps.forEach((expected, k) => {
    const got = tracker.faps(modelFrame(k), modelVectors.width, modelVectors.height);
    for (const [n, value] of Object.entries(expected)) {
      // float32 frames on the Python side, and a Cholesky start against an inverse: 1e-5
      const err = Math.abs(got.get(Number(n)) - value) / (1 + Math.abs(value));
      worstModel = Math.max(worstModel, err);
      assert.ok(err < 1e-5, `frame ${k} FAP ${n}: JS ${got.get(Number(n))}, Python ${value}`);
    }
  });
});

test('under the model fit an open mouth opens the jaw and lowers the lower lip', () => {
  const tracker = new FapTracker(table, map, { model });
  tracker.setNeutral(modelFrame(modelVectors.neutral), modelVectors.width, modelVectors.height);
  const open = modelVectors.faps.map((f) => f['3']);
  const k = open.indexOf(Math.max(...open));
  const got = tracker.faps(modelFrame(k), modelVectors.width, modelVectors.height);
  assert.ok(got.get(3) > 100, `open_jaw ${got.get(3)}`);
});

test('the model fit agrees to float32 rounding, not merely within the tolerance', () => {
  assert.ok(worstModel < 1e-6, `worst relative difference ${worstModel}`);
});
