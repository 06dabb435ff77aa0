// Feature-point markers: coloured by confidence; a hit on the surface picks the nearest vertex.
import { test } from 'node:test';
import assert from 'node:assert/strict';

import { confidenceKey, nearestCorner, sourceVertex } from '../src/points.js';
import { FaceModel } from '../src/viewer.js';

test('confidence bands follow fdp check: below 0.5 is for review', () => {
  assert.equal(confidenceKey(0.95), 'high');
  assert.equal(confidenceKey(0.6), 'medium');
  assert.equal(confidenceKey(0.3), 'low');
  assert.equal(confidenceKey(null), 'hand');
  assert.equal(confidenceKey(0.95, true), 'edited');
});

test('a hit picks the nearest corner, through split draw vertices, by live positions', () => {
  const positions = new Float32Array([0, 0, 0, 1, 0, 0, 1, 1, 0, 0, 1, 0]);
  const indices = new Uint32Array([0, 1, 2, 0, 2, 3]);
  const cornerUvs = new Float32Array([0, 0, 1, 0, 1, 1, 0.5, 0.5, 1, 1, 0, 1]);
  const face = new FaceModel({ positions, indices, cornerUvs });
  assert.equal(sourceVertex(face, 4), 0, 'the split copy of vertex 0');
  assert.equal(sourceVertex(face, 2), 2);
  assert.equal(nearestCorner(face, [4, 2, 3], { x: 0.1, y: 0.2, z: 0 }), 0);
  assert.equal(nearestCorner(face, [4, 2, 3], { x: 0.1, y: 0.9, z: 0 }), 3);
  const deltas = new Float32Array(12);
  deltas[3 * 3] = 5; // vertex 3 moves far away: the live position decides
  face.applyDeltas(deltas);
  assert.equal(nearestCorner(face, [4, 2, 3], { x: 0.1, y: 0.9, z: 0 }), 0);
});
