// Compact mode under the calibrated semantics, against the server: the demo face's operator as
// the server sends it and the deltas the server computes (tests/vectors/compact/, written by
// tests/unit/client/test_compact_vectors.py). The page's deformer must reproduce them to float
// rounding: the semantics is folded into the operator, so every path plays the same face.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { readFileSync } from 'node:fs';

import { CompactDeformer } from '../src/compact.js';
import { decodeMessage } from '../src/protocol.js';

const folder = new URL('../../../tests/vectors/compact/', import.meta.url);
const vectors = JSON.parse(readFileSync(new URL('demo_calibrated.json', folder)));
const f32 = (b64) => {
  const raw = Buffer.from(b64, 'base64');
  return new Float32Array(raw.buffer.slice(raw.byteOffset, raw.byteOffset + raw.byteLength));
};

test('the page plays the calibrated operator as the server deforms the face', () => {
  const op = decodeMessage(new Uint8Array(readFileSync(new URL('demo_calibrated.msgpack', folder))));
  assert.equal(op.type, 'operator');
  assert.equal(vectors.semantics, 'calibrated');
  const deformer = new CompactDeformer(op, f32(vectors.neutral_f32));
  const out = new Float32Array(vectors.vertices * 3);
  vectors.frames.forEach((frame, k) => {
    deformer.deformInto(new Map(Object.entries(frame).map(([n, v]) => [Number(n), v])), out);
    const expected = f32(vectors.deltas_f32[k]);
    let worst = 0;
    for (let i = 0; i < out.length; i++) worst = Math.max(worst, Math.abs(out[i] - expected[i]));
    assert.ok(worst < vectors.tolerance, `frame ${k}: worst difference ${worst} cm`);
  });
});
