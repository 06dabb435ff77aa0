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

test('a rigid part turns about its pivot, then shifts: the eyeball turns about its moved centre', () => {
  // vertex 0 at the origin is the eyeball centre (and pivot), vertex 1 at (1, 0, 0) on its rim
  const rigid = [{
    name: 'left_eye',
    vertices: Uint32Array.from([0, 1]),
    pivot: [0, 0, 0],
    rot: [[23, 1, 1]],
    shift: [[27, 2, 1, 0.5]],
  }];
  const d = new CompactDeformer(operator({ rigid }), neutral);
  const out = new Float32Array(9);
  d.deformInto(new Map([[27, 2]]), out);
  // thrust alone: both move 2 × 0.5 along +z
  assert.deepEqual(Array.from(out.slice(0, 6)), [0, 0, 1, 0, 0, 1]);
  d.deformInto(new Map([[27, 2], [23, 0.3 / 1e-5]]), out);
  // thrust + yaw: the centre moves by exactly the thrust, not sideways by thrust × sin(yaw)
  const centre = Array.from(out.slice(0, 3));
  [0, 0, 1].forEach((v, i) => assert.ok(Math.abs(centre[i] - v) < 1e-6, `centre moved by ${centre}`));
  // the rim turns +0.3 rad about +y through the centre: (cos, 0, -sin) + thrust - neutral
  const rim = Array.from(out.slice(3, 6));
  [Math.cos(0.3) - 1, 0, 1 - Math.sin(0.3)].forEach((v, i) => assert.ok(Math.abs(rim[i] - v) < 1e-6, `rim moved by ${rim}`));
  assert.deepEqual(Array.from(out.slice(6, 9)), [0, 0, 0], 'vertices outside the part stay');
});

test('a later head part carries the thrust eyeball, in its socket, along the head forward axis', () => {
  const rigid = [
    { name: 'left_eye', vertices: Uint32Array.from([0]), pivot: [0, 0, 0], rot: [[23, 1, 1]], shift: [[27, 2, 1, 0.5]] },
    { name: 'head', vertices: Uint32Array.from([0, 1, 2]), pivot: [0, -1, 0], rot: [[49, 1, 1]] },
  ];
  const d = new CompactDeformer(operator({ rigid }), neutral);
  const out = new Float32Array(9);
  d.deformInto(new Map([[27, 2], [23, 0.3 / 1e-5], [49, 0.2 / 1e-5]]), out);
  // eyeball centre: (0, 0, 1) after the thrust, then turned 0.2 rad about +y through the head pivot
  const expected = [Math.sin(0.2), 0, Math.cos(0.2)];
  const centre = Array.from(out.slice(0, 3));
  expected.forEach((v, i) => assert.ok(Math.abs(centre[i] - v) < 1e-6, `centre moved by ${centre}`));
});

test('an operator for another vertex count is refused', () => {
  assert.throws(() => new CompactDeformer(operator(), new Float32Array(12)), RangeError);
});

test('visemes and expressions fold in with the face profiles, then unidirectional FAPs clamp', () => {
  const op = operator();
  op.visemes = new Float32Array(15 * NUM_FAPS);
  op.expressions = new Float32Array(7 * NUM_FAPS);
  op.visemes[4 * NUM_FAPS + (3 - 1)] = 63; // viseme 4 opens FAP 3 by 63 units
  op.visemes[9 * NUM_FAPS + (6 - 1)] = 126; // viseme 9 moves FAP 6
  op.expressions[2 * NUM_FAPS + (3 - 1)] = -400; // expression 2 pulls FAP 3 negative
  op.unidirectional = new Uint8Array(NUM_FAPS);
  op.unidirectional[3 - 1] = 1;
  const d = new CompactDeformer(op, neutral);
  const out = new Float32Array(9);
  // blend 21 of 63: 1/3 of viseme 4, 2/3 of viseme 9
  d.deformInto(new Map([[3, 79]]), out, [4, 9, 21, 0]);
  // FAP 3 = 79 + 21 = 100 -> fp0.y = -1; FAP 6 = 84 -> fp1.x = 1.68
  assert.ok(Math.abs(out[1] - -1) < 1e-5, `fp0.y ${out[1]}`);
  assert.ok(Math.abs(out[3] - 0.5 * 1.68) < 1e-5, `v1.x ${out[3]}`);
  // intensity 63 of expression 2: FAP 3 = 79 - 400 < 0, clamped at rest
  d.deformInto(new Map([[3, 79]]), out, null, [2, 63, 0, 0, 0, 0]);
  assert.equal(out[1], 0);
  // without profiles in the operator the fields are ignored (a minimal operator)
  const plain = new CompactDeformer(operator(), neutral);
  plain.deformInto(new Map([[3, 100]]), out, [4, 9, 21, 0], [2, 63, 0, 0, 0, 0]);
  assert.ok(Math.abs(out[1] - -1) < 1e-6);
});

test('profiles of the wrong size are refused', () => {
  const op = operator();
  op.visemes = new Float32Array(14 * NUM_FAPS);
  assert.throws(() => new CompactDeformer(op, neutral), RangeError);
});
