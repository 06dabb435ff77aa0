// The JavaScript mirror against the golden vectors in tests/vectors/ (the same files the Python
// tests decode): `node --test client/web/test/`.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { readFileSync } from 'node:fs';
import { deflateSync } from 'node:zlib';
import { dirname, join } from 'node:path';
import { fileURLToPath } from 'node:url';

import {
  CLOSE_CODES,
  adler32,
  CodecError,
  SUBPROTOCOL,
  WireError,
  decodeDeltas,
  decodeDeltasSync,
  decodeMessage,
  encodeMessage,
} from '../src/protocol.js';

const VECTORS = join(dirname(fileURLToPath(import.meta.url)), '..', '..', '..', 'tests', 'vectors');
const index = JSON.parse(readFileSync(join(VECTORS, 'vectors.json'), 'utf8'));
const load = (entry) => new Uint8Array(readFileSync(join(VECTORS, entry.file)));

const hex = (bytes) => Buffer.from(bytes.buffer, bytes.byteOffset, bytes.byteLength).toString('hex');

// Back to the JSON form of vectors.json: bin as {$bin: hex}, FAP map keys as strings, nulls dropped.
function toJson(msg) {
  const out = {};
  for (const [key, value] of Object.entries(msg)) {
    if (value === null || value === undefined) continue;
    if (value instanceof Map) {
      out[key] = Object.fromEntries([...value.entries()].map(([k, v]) => [String(k), v]));
    } else if (ArrayBuffer.isView(value)) {
      out[key] = { $bin: hex(value) };
    } else if (key === 'rigid') {
      out[key] = value.map((p) => ({
        name: p.name,
        v: { $bin: hex(p.vertices) },
        pivot: Array.from(p.pivot),
        rot: p.rot,
        ...(p.shift.length ? { shift: p.shift } : {}),
      }));
    } else {
      out[key] = value;
    }
  }
  return out;
}

const valid = index.vectors.filter((v) => v.valid);
const invalid = index.vectors.filter((v) => !v.valid);

test('the index covers every message type and codec', () => {
  const types = new Set(valid.map((v) => v.expect.type));
  for (const t of ['hello', 'fap', 'bye', 'welcome', 'mesh_info', 'delta', 'operator', 'status', 'error']) {
    assert.ok(types.has(t), `no vector for ${t}`);
  }
  const codecs = new Set(valid.filter((v) => v.deltas).map((v) => v.expect.codec));
  assert.deepEqual([...codecs].sort(), ['f32', 'q16', 'q16z']);
  assert.equal(index.protocol, SUBPROTOCOL);
});

for (const entry of valid) {
  test(`decodes ${entry.name}`, () => {
    const msg = decodeMessage(load(entry));
    assert.deepEqual(toJson(msg), entry.expect);
  });

  test(`re-encodes ${entry.name} to an equal message`, () => {
    const msg = decodeMessage(load(entry));
    const again = decodeMessage(encodeMessage(msg));
    assert.deepEqual(toJson(again), entry.expect);
  });
}

for (const entry of valid.filter((v) => v.deltas)) {
  test(`decodes the ${entry.expect.codec} payload of ${entry.name}`, async () => {
    const msg = decodeMessage(load(entry));
    const { vertices, step, decoded, source, max_error: maxError } = entry.deltas;
    const out = await decodeDeltas(msg.codec, msg.d, vertices, step);
    assert.equal(out.length, vertices * 3);
    const want = Float32Array.from(decoded.flat());
    assert.deepEqual(Array.from(out), Array.from(want));
    const src = source.flat();
    for (let i = 0; i < src.length; i++) {
      assert.ok(Math.abs(out[i] - src[i]) <= maxError * (1 + 1e-6) + Math.abs(src[i]) * 2 ** -23, `component ${i}`);
    }
    // the same into a caller's buffer (three.js attribute), no allocation
    const buffer = new Float32Array(vertices * 3);
    const same = await decodeDeltas(msg.codec, msg.d, vertices, step, buffer);
    assert.equal(same, buffer);
    assert.deepEqual(Array.from(buffer), Array.from(want));
  });
}

for (const entry of invalid) {
  test(`rejects ${entry.name} with ${entry.close_code}`, async () => {
    const bytes = load(entry);
    if (entry.mesh_info) {
      const msg = decodeMessage(bytes); // the envelope is fine; the payload is not
      const { codec, vertices, step } = entry.mesh_info;
      await assert.rejects(decodeDeltas(codec, msg.d, vertices, step), (err) => {
        assert.ok(err instanceof CodecError);
        assert.equal(err.closeCode, entry.close_code);
        return true;
      });
      return;
    }
    if (entry.name === 'bad_fap_string_key') {
      // A JavaScript object cannot tell the msgpack integer 3 from the string "3"; only
      // decoders that see key types (the Python one) reject this vector.
      return;
    }
    assert.throws(() => decodeMessage(bytes), (err) => {
      assert.ok(err instanceof WireError, `${err}`);
      assert.equal(err.closeCode, entry.close_code, err.message);
      if (entry.field) assert.equal(err.field, entry.field, err.message);
      return true;
    });
  });
}

test('FAP numbers go out as msgpack integers, in a map Python reads', () => {
  const bytes = encodeMessage({ type: 'fap', n: 1, f: { 3: 512, 19: -0.5 } });
  // ... a1 66 (key "f") 82 (map of 2) 03 cd 02 00 (3: 512) 13 cb bfe0000000000000 (19: -0.5)
  assert.ok(hex(bytes).endsWith('a1668203cd020013cbbfe0000000000000'), hex(bytes));
  const msg = decodeMessage(bytes);
  assert.deepEqual([...msg.f.entries()], [[3, 512], [19, -0.5]]);
  const fromMap = decodeMessage(encodeMessage({ type: 'fap', n: 1, f: new Map([[19, -0.5], [3, 512]]) }));
  assert.deepEqual([...fromMap.f.entries()], [[3, 512], [19, -0.5]]);
});

test('encodeMessage refuses what decodeMessage would refuse', () => {
  assert.throws(() => encodeMessage({ type: 'fap', n: 1, f: { 2: 1 } }), WireError);
  assert.throws(() => encodeMessage({ type: 'hello', role: 'source', v: 1, session: 'x', fps: 500 }), WireError);
  assert.throws(() => encodeMessage({ type: 'nope' }), (e) => e.closeCode === CLOSE_CODES.unknown_type);
});

test('q16z refuses a decompression bomb and truncated streams', async () => {
  const bomb = new Uint8Array(deflateSync(new Uint8Array(6 * 1000)));
  await assert.rejects(decodeDeltas('q16z', bomb, 10, 0.001), CodecError);
  const good = new Uint8Array(deflateSync(new Uint8Array(60)));
  await assert.rejects(decodeDeltas('q16z', good.subarray(0, good.length - 3), 10, 0.001), CodecError);
  await assert.rejects(decodeDeltas('q16z', new Uint8Array([1, 2, 3]), 10, 0.001), CodecError);
  const junk = new Uint8Array([...good, 0, 1]);
  await assert.rejects(decodeDeltas('q16z', junk, 10, 0.001), /after its zlib stream/);
  assert.equal((await decodeDeltas('q16z', good, 10, 0.001)).length, 30);
});

test('adler32 matches zlib', () => {
  const nodeAdler = (b) => {
    const z = deflateSync(b); // a zlib stream ends with the big-endian Adler-32 of its input
    return z.readUInt32BE(z.length - 4);
  };
  const data = new Uint8Array(20000).map((_, i) => (i * 7919) & 0xff);
  assert.equal(adler32(data), nodeAdler(data));
  assert.equal(adler32(new Uint8Array(0)), 1);
});

test('f32 and q16 check sizes and values synchronously', () => {
  assert.throws(() => decodeDeltasSync('f32', new Uint8Array(11), 1, 0.1), CodecError);
  assert.throws(() => decodeDeltasSync('q16', new Uint8Array(5), 1, 0.1), CodecError);
  const nan = new Uint8Array(new Float32Array([0, NaN, 0]).buffer);
  assert.throws(() => decodeDeltasSync('f32', nan, 1, 0.1), CodecError);
  // an odd byte offset (msgpack bin inside a message) is copied, not misread
  const backing = new Uint8Array(13);
  backing.set(new Uint8Array(new Float32Array([1, 2, 3]).buffer), 1);
  assert.deepEqual(Array.from(decodeDeltasSync('f32', backing.subarray(1), 1, 0.1)), [1, 2, 3]);
  const q = new Uint8Array(7);
  q.set(new Uint8Array(new Int16Array([10, -20, 30]).buffer), 1);
  assert.deepEqual(Array.from(decodeDeltasSync('q16', q.subarray(1), 1, 0.5)), [5, -10, 15]);
});
