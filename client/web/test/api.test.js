import { test } from 'node:test';
import assert from 'node:assert/strict';

import { parseGeometry } from '../src/api.js';
import { DeltaDecoder } from '../src/delta_codec.js';

const bytes = (typed) => new Uint8Array(typed.buffer, typed.byteOffset, typed.byteLength);

test('geometry maps become typed arrays; bad indices and counts are refused', () => {
  const positions = Float32Array.from([0, 0, 0, 1, 0, 0, 0, 1, 0]);
  const geometry = parseGeometry({
    vertex_count: 3,
    positions: bytes(positions),
    indices: bytes(Uint32Array.from([0, 1, 2])),
    normals: bytes(new Float32Array(9)),
    uvs: null,
    feature_points: { '2.1': 0 },
  });
  assert.deepEqual(Array.from(geometry.positions), Array.from(positions));
  assert.deepEqual(Array.from(geometry.indices), [0, 1, 2]);
  assert.equal(geometry.uvs, null);
  assert.deepEqual(geometry.featurePoints, { '2.1': 0 });
  // a misaligned view (msgpack hands out slices of one buffer) is copied, not misread
  const shifted = new Uint8Array(13);
  shifted.set(bytes(Uint32Array.from([2, 1, 0])), 1);
  const g2 = parseGeometry({ positions: bytes(positions), indices: shifted.subarray(1) });
  assert.deepEqual(Array.from(g2.indices), [2, 1, 0]);
  assert.throws(
    () => parseGeometry({ positions: bytes(positions), indices: bytes(Uint32Array.from([0, 1, 3])) }),
    /triangle index 3/,
  );
  assert.throws(
    () => parseGeometry({ vertex_count: 4, positions: bytes(positions), indices: bytes(Uint32Array.from([0, 1, 2])) }),
    /4 vertices/,
  );
});

test('a textured geometry carries its UVs per corner and what its texture is', () => {
  const positions = Float32Array.from([0, 0, 0, 1, 0, 0, 0, 1, 0]);
  const corners = Float32Array.from([0, 0, 1, 0, 0, 1]);
  const texture = { media_type: 'image/png', width: 4, height: 4, bytes: 99 };
  const geometry = parseGeometry({
    positions: bytes(positions),
    indices: bytes(Uint32Array.from([0, 1, 2])),
    corner_uvs: bytes(corners),
    texture,
  });
  assert.deepEqual(Array.from(geometry.cornerUvs), Array.from(corners));
  assert.deepEqual(geometry.texture, texture);
  const plain = parseGeometry({ positions: bytes(positions), indices: bytes(Uint32Array.from([0, 1, 2])) });
  assert.equal(plain.cornerUvs, null);
  assert.equal(plain.texture, null);
  assert.throws(
    () => parseGeometry({ positions: bytes(positions), indices: bytes(Uint32Array.from([0, 1, 2])), corner_uvs: bytes(new Float32Array(4)) }),
    /2 corner UVs for 3 triangle corners/,
  );
});

test('the delta decoder fills one buffer: q16 planar codes times the step, and q16z inflated from byte planes', async () => {
  const V = 2;
  const step = 0.5;
  const codes = Int16Array.from([1, 2, -3, -4, 5, 6]); // x0 x1 | y0 y1 | z0 z1
  const d = new DeltaDecoder(V, step);
  const out = d.decode('q16', bytes(codes));
  assert.deepEqual(Array.from(out), [0.5, -1.5, 2.5, 1, -2, 3]);
  assert.equal(d.decode('q16', bytes(codes)), out, 'the same buffer every frame');
  // q16z deflates the low-byte plane followed by the high-byte plane of the codes
  const raw = bytes(codes);
  const planes = new Uint8Array(raw.length);
  for (let i = 0; i < raw.length / 2; i++) {
    planes[i] = raw[2 * i];
    planes[raw.length / 2 + i] = raw[2 * i + 1];
  }
  const stream = new Blob([planes]).stream().pipeThrough(new CompressionStream('deflate'));
  const z = new Uint8Array(await new Response(stream).arrayBuffer());
  assert.deepEqual(Array.from(d.decode('q16', await d.inflate(z))), [0.5, -1.5, 2.5, 1, -2, 3]);
  assert.throws(() => d.decode('q16', new Uint8Array(10)));
});
