import { test } from 'node:test';
import assert from 'node:assert/strict';

import { CompactDeformer } from '../src/compact.js';

const NUM_FAPS = 68;

/** Two feature points, three vertices; FAP 3 moves FP 0 down by 0.01/unit, FAP 6 FP 1 left. */
function operator({ perAxis = false, rigid = [] } = {}) {
  const V = 3;
  const K = 2;
  const W = 2;
  const A = new Float32Array(3 * K * NUM_FAPS);
  A[1 * NUM_FAPS + (3 - 1)] = -0.01; // row fp0.y, column FAP 3
  A[3 * NUM_FAPS + (6 - 1)] = 0.02; // row fp1.x, column FAP 6
  const indices = Uint8Array.from([0, 1, 1, 0, 0, 0]);
  const w = [1, 0, 0.5, 0.25, 0, 0];
  const weights = perAxis ? Float32Array.from(w.flatMap((x) => [x, x, x])) : Float32Array.from(w);
  return {
    vertices: V,
    feature_points: K,
    ell_shape: [V, W],
    weights_shape: perAxis ? [V, W, 3] : [V, W],
    indices,
    weights,
    A,
    rigid,
  };
}

const neutral = Float32Array.from([0, 0, 0, 1, 0, 0, 0, 1, 0]);

for (const perAxis of [false, true]) {
  test(`ELL weights times A @ f (${perAxis ? 'per-axis' : 'shared'} weights)`, () => {
    const d = new CompactDeformer(operator({ perAxis }), neutral);
    const out = new Float32Array(9).fill(99);
    d.deformInto(new Map([[3, 100], [6, 50]]), out);
    // fp0 = (0, -1, 0), fp1 = (1, 0, 0)
    const expected = [0, -1, 0, 0.5, -0.25, 0, 0, 0, 0];
    out.forEach((v, i) => assert.ok(Math.abs(v - expected[i]) < 1e-6, `out[${i}] = ${v}, expected ${expected[i]}`));
    d.deformInto({ 3: 0 }, out);
    assert.deepEqual(Array.from(out), new Array(9).fill(0));
  });
}

test('a rigid part turns about its pivot by value × 1e-5 rad, right-handed', () => {
  const rigid = [{ name: 'head', vertices: Uint32Array.from([1]), pivot: [0, 0, 0], rot: [[49, 1, 1]] }];
  const d = new CompactDeformer(operator({ rigid }), neutral);
  const out = new Float32Array(9);
  d.deformInto(new Map([[49, (Math.PI / 2) / 1e-5]]), out);
  // vertex 1 at (1, 0, 0) turned +90° about +y lands on (0, 0, -1)
  assert.ok(Math.abs(out[3] - -1) < 1e-5 && Math.abs(out[5] - -1) < 1e-5, `got ${Array.from(out.slice(3, 6))}`);
  assert.equal(out[0], 0, 'vertices outside the part do not turn');
});

test('an operator for another vertex count is refused', () => {
  assert.throws(() => new CompactDeformer(operator(), new Float32Array(12)), RangeError);
});
