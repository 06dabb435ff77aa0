import { test } from 'node:test';
import assert from 'node:assert/strict';

import { FRAME_MARGIN, frameDistance, usedBounds } from '../src/framing.js';

// a unit square of two triangles at z = 0, and two unused vertices far away (bounding-box
// corners a head's file may carry)
const positions = new Float32Array([
  0, 0, 0, 1, 0, 0, 1, 1, 0, 0, 1, 0,
  -40, -40, -40, 40, 40, 40,
]);
const indices = new Uint32Array([0, 1, 2, 0, 2, 3]);

test('the framing sphere holds the vertices the triangles use, not the unused ones', () => {
  const { center, radius, used } = usedBounds(positions, indices);
  assert.deepEqual(center, [0.5, 0.5, 0]);
  assert.ok(Math.abs(radius - Math.SQRT1_2) < 1e-6, `radius ${radius}`);
  assert.equal(used, 4);
});

test('without triangles every vertex is framed', () => {
  const { radius, used } = usedBounds(positions, new Uint32Array(0));
  assert.equal(used, 6);
  assert.ok(radius > 60);
});

test('a portrait view stands further back than a landscape one', () => {
  const wide = frameDistance(1, 35, 1.5);
  const tall = frameDistance(1, 35, 0.5);
  assert.ok(Math.abs(wide - FRAME_MARGIN / Math.sin((17.5 * Math.PI) / 180)) < 1e-9);
  assert.ok(tall > wide * 1.9, `${tall} vs ${wide}`);
});
