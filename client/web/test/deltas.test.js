import { test } from 'node:test';
import assert from 'node:assert/strict';

import { DeltaApplier, nonZeroRange } from '../src/deltas.js';
import { computeNormalsInto } from '../src/normals.js';
import { weightsToColors } from '../src/heatmap.js';

test('nonZeroRange is vertex aligned and empty for all-zero deltas', () => {
  assert.deepEqual(nonZeroRange(new Float32Array(9)), [0, 0]);
  const d = new Float32Array(12);
  d[4] = 1; // vertex 1, y
  d[7] = -1; // vertex 2, y
  assert.deepEqual(nonZeroRange(d), [3, 9]);
});

test('positions = neutral + delta, and vertices that stop moving go back to neutral', () => {
  const neutral = Float32Array.from([0, 0, 0, 1, 1, 1, 2, 2, 2, 3, 3, 3]);
  const positions = Float32Array.from(neutral);
  const a = new DeltaApplier(neutral);
  const d1 = new Float32Array(12);
  d1[9] = 0.5; // vertex 3 x
  assert.deepEqual(a.apply(d1, positions), { start: 9, count: 3 });
  assert.equal(positions[9], 3.5);
  const d2 = new Float32Array(12);
  d2[1] = 0.25; // vertex 0 y; vertex 3 must be reset
  const r = a.apply(d2, positions);
  assert.deepEqual(r, { start: 0, count: 12 });
  assert.equal(positions[9], 3);
  assert.equal(positions[1], 0.25);
  assert.deepEqual(a.apply(new Float32Array(12), positions), { start: 0, count: 3 });
  assert.deepEqual(Array.from(positions), Array.from(neutral));
  assert.deepEqual(a.apply(new Float32Array(12), positions), { start: 0, count: 0 });
  assert.throws(() => a.apply(new Float32Array(3), positions), RangeError);
});

test('normals of a flat square point along +z and have unit length', () => {
  const positions = Float32Array.from([0, 0, 0, 1, 0, 0, 1, 1, 0, 0, 1, 0]);
  const indices = Uint32Array.from([0, 1, 2, 0, 2, 3]);
  const normals = new Float32Array(12).fill(7);
  computeNormalsInto(positions, indices, normals);
  for (let v = 0; v < 4; v += 1) assert.deepEqual(Array.from(normals.slice(v * 3, v * 3 + 3)), [0, 0, 1]);
});

test('weights colour the mesh: zero weight and the maximum get the ramp ends', () => {
  const colors = new Float32Array(9);
  const { max, nonZero } = weightsToColors(Float32Array.from([0, 0.5, 1]), colors);
  assert.equal(max, 1);
  assert.equal(nonZero, 2);
  assert.notDeepEqual(Array.from(colors.slice(0, 3)), Array.from(colors.slice(6, 9)));
  assert.ok(colors[8] < colors[6], 'the top of the ramp is warm (more red than blue)');
  const none = new Float32Array(6);
  assert.deepEqual(weightsToColors(Float32Array.from([0, Number.NaN]), none), { max: 0, nonZero: 0 });
});
