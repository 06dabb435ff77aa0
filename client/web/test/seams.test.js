// UV seams: a vertex with several corner UVs gets one draw vertex per UV, and moves as one.
import { test } from 'node:test';
import assert from 'node:assert/strict';

import { splitCorners } from '../src/seams.js';
import { FaceModel } from '../src/viewer.js';

// A quad of two triangles sharing the edge 0-2; vertex 0 has UV (0, 0) in the first triangle
// and (0.5, 0.5) in the second: a seam. Vertex 2 has (1, 1) in both.
const POSITIONS = new Float32Array([0, 0, 0, 1, 0, 0, 1, 1, 0, 0, 1, 0]);
const INDICES = new Uint32Array([0, 1, 2, 0, 2, 3]);
const CORNER_UVS = new Float32Array([0, 0, 1, 0, 1, 1, 0.5, 0.5, 1, 1, 0, 1]);

test('each distinct UV of a vertex gets its own draw vertex, appended after the vertices', () => {
  const split = splitCorners(INDICES, CORNER_UVS, 4);
  assert.equal(split.drawCount, 5);
  assert.deepEqual(Array.from(split.source), [0]);
  assert.deepEqual(Array.from(split.drawIndices), [0, 1, 2, 4, 2, 3]);
  assert.deepEqual(Array.from(split.uvs), [0, 0, 1, 0, 1, 1, 0, 1, 0.5, 0.5]);
});

test('corners that repeat a split UV share its draw vertex', () => {
  const indices = new Uint32Array([0, 1, 2, 0, 2, 3, 0, 3, 1]);
  const uvs = new Float32Array([0, 0, 1, 0, 1, 1, 0.5, 0.5, 1, 1, 0, 1, 0.5, 0.5, 0, 1, 1, 0]);
  const split = splitCorners(indices, uvs, 4);
  assert.equal(split.drawCount, 5);
  assert.equal(split.drawIndices[3], 4);
  assert.equal(split.drawIndices[6], 4);
});

test('corner UVs of the wrong length are refused', () => {
  assert.throws(() => splitCorners(INDICES, new Float32Array(4), 4), /corner UVs/);
});

test('a split vertex moves, shades and colours as one with its vertex', () => {
  const face = new FaceModel({ positions: POSITIONS, indices: INDICES, cornerUvs: CORNER_UVS });
  assert.equal(face.vertexCount, 4);
  assert.equal(face.drawCount, 5);
  assert.equal(face.live.length, 12, 'per-vertex positions stay V*3');
  assert.equal(face.geometry.getAttribute('uv').count, 5);
  assert.equal(face.geometry.index.array[3], 4);
  const deltas = new Float32Array(12);
  deltas[2] = 0.75; // vertex 0 out of the plane
  face.applyDeltas(deltas);
  face.flush();
  const pos = face.position.array;
  assert.deepEqual(Array.from(pos.subarray(12, 15)), Array.from(pos.subarray(0, 3)));
  assert.equal(pos[14], 0.75);
  const nrm = face.normal.array;
  assert.deepEqual(Array.from(nrm.subarray(12, 15)), Array.from(nrm.subarray(0, 3)));
  assert.ok(face.position.updateRanges.some((r) => r.start === 12 && r.count === 3), 'the split copy is uploaded');
  assert.deepEqual(face.splitReport(), { drawVertices: 5, splits: 1, gap: 0 });
  face.vertexColors.set([1, 0, 0], 0);
  face.colorsChanged();
  assert.deepEqual(Array.from(face.color.array.subarray(12, 15)), [1, 0, 0]);
});

test('a face without corner UVs keeps one draw vertex per vertex', () => {
  const face = new FaceModel({ positions: POSITIONS, indices: INDICES });
  assert.equal(face.drawCount, 4);
  assert.equal(face.position.array.length, 12);
  assert.equal(face.geometry.index.array, INDICES);
});
