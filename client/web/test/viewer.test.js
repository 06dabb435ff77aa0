// FaceModel's buffer discipline: allocated once, updated in place, uploaded by range.
import { test } from 'node:test';
import assert from 'node:assert/strict';

import { FaceModel } from '../src/viewer.js';
import { syntheticFace } from '../src/bench.js';

function model() {
  return new FaceModel(syntheticFace(400)); // a 20 × 20 grid
}

test('deltas update the live positions in place and mark only the moved range', () => {
  const face = model();
  const buffer = face.position.array;
  const deltas = new Float32Array(buffer.length);
  deltas[30 * 3 + 1] = 0.5; // vertex 30 up
  deltas[35 * 3 + 2] = -0.25; // vertex 35 back
  face.applyDeltas(deltas);
  assert.equal(face.position.array, buffer, 'no new position array');
  assert.equal(buffer[30 * 3 + 1], face.neutral[30 * 3 + 1] + 0.5);
  assert.ok(face.flush());
  assert.deepEqual(face.position.updateRanges, [{ start: 90, count: 18 }]);
  assert.ok(face.position.version > 0, 'needsUpdate was set');
  // normals: the one-ring of vertices 30..35 reaches one grid row (20 vertices) either way
  const [range] = face.normal.updateRanges;
  assert.ok(range.start <= (30 - 20) * 3 && range.start + range.count >= (35 + 20 + 1) * 3, JSON.stringify(range));
  assert.ok(range.count < face.normal.array.length, 'not the whole buffer');
  assert.equal(face.flush(), false, 'nothing pending after a flush');
});

test('a vertex that stops moving is put back to neutral and re-uploaded', () => {
  const face = model();
  const d = new Float32Array(face.position.array.length);
  d[100 * 3] = 1;
  face.applyDeltas(d);
  face.flush();
  face.position.clearUpdateRanges(); // what the renderer does after uploading
  face.applyDeltas(new Float32Array(d.length));
  assert.equal(face.position.array[300], face.neutral[300]);
  face.flush();
  assert.deepEqual(face.position.updateRanges, [{ start: 300, count: 3 }]);
});

test('normals of the bent grid stay unit length after a deformation', () => {
  const face = model();
  const d = new Float32Array(face.position.array.length).map((_, i) => (i % 3 === 2 ? 0.1 * Math.sin(i) : 0));
  face.applyDeltas(d);
  face.flush();
  const n = face.normal.array;
  for (let v = 0; v < face.vertexCount; v += 1) {
    const len = Math.hypot(n[v * 3], n[v * 3 + 1], n[v * 3 + 2]);
    assert.ok(Math.abs(len - 1) < 1e-5, `vertex ${v} normal length ${len}`);
  }
});
