// FaceLink: the order in which a viewer stream's messages build the face, decoder and compact
// deformer, with face loads the test resolves by hand.
import { test } from 'node:test';
import assert from 'node:assert/strict';

import { ERROR_LOG_LIMIT, ErrorLog, FaceLink, sameGeometry } from '../src/face_link.js';

function deferred() {
  let resolve;
  let reject;
  const promise = new Promise((res, rej) => { resolve = res; reject = rej; });
  return { promise, resolve, reject };
}

/** A face as FaceModel presents it, remembering every delta buffer applied to it. */
function fakeFace(id, vertices, offset = 0) {
  const neutral = new Float32Array(vertices * 3).map((_, i) => i + offset);
  return {
    id,
    vertexCount: vertices,
    neutral,
    indices: new Uint32Array([0, 1, 2]),
    applied: [],
    applyDeltas(d) { this.applied.push(Float32Array.from(d)); },
  };
}

/** A link whose loads wait for the test: `loads` lists {id, current, done: deferred}. */
function harness() {
  const loads = [];
  const errors = [];
  const updates = [];
  const inflates = [];
  const link = new FaceLink({
    load: (id, current) => {
      const done = deferred();
      loads.push({ id, current, done });
      return done.promise;
    },
    report: (text) => errors.push(text),
    onUpdate: (ms, n) => updates.push(n),
    makeDecoder: (vertices, step) => ({
      vertices,
      step,
      decode: (codec, bytes) => new Float32Array(vertices * 3).fill(bytes[0]),
      inflate: () => {
        const d = deferred();
        inflates.push(d);
        return d.promise;
      },
    }),
    makeDeformer: (op, neutral) => ({
      op,
      neutral,
      deformInto(faps, out) { out.fill(faps.get(3) ?? 0); },
    }),
  });
  return { link, loads, errors, updates, inflates };
}

const settle = () => new Promise((resolve) => setTimeout(resolve, 0));

/** The i-th load the link asked for (queued work starts on a later microtask). */
async function nth(h, i) {
  for (let tries = 0; h.loads.length <= i && tries < 50; tries += 1) await settle();
  assert.ok(h.loads.length > i, `load #${i} was never requested (${h.loads.length} so far)`);
  return h.loads[i];
}

/** The link watching face `id` (`vertices` long) and live on it: the common first steps. */
async function liveOn(h, id, vertices, extra = {}) {
  const loading = h.link.watch(id);
  const face = fakeFace(id, vertices);
  (await nth(h, 0)).done.resolve(face);
  await loading;
  await h.link.meshInfo(info(id, vertices, extra));
  return face;
}

const info = (mesh, vertices, extra = {}) => ({ type: 'mesh_info', mesh, vertices, codec: 'f32', step: 0.001, bbox_diagonal: 1, ...extra });
const operator = (vertices) => ({ type: 'operator', vertices });
const fap = (n, v) => ({ type: 'fap', n, f: new Map([[3, v]]) });
const delta = (n, value, codec = 'f32') => ({ type: 'delta', n, codec, d: new Uint8Array([value]) });

test('the operator waits for the face mesh_info is still loading (compact, stale ?mesh=)', async () => {
  const h = harness();
  await h.link.watch(null); // ?mesh= named a face the server does not list: nothing loaded
  const infoDone = h.link.meshInfo(info('demo', 4, { compact: true }));
  const opDone = h.link.operator(operator(4)); // on the socket right behind mesh_info
  assert.equal(h.link.fap(fap(1, 5)), false, 'no deformer yet: dropped');
  const demo = fakeFace('demo', 4, 100);
  (await nth(h, 0)).done.resolve(demo);
  await infoDone;
  await opDone;
  assert.deepEqual(h.errors, []);
  assert.equal(h.link.face, demo);
  assert.equal(h.link.deformer.neutral, demo.neutral, 'built on the face mesh_info named');
  assert.equal(h.link.mode, 'compact');
  assert.equal(h.link.fap(fap(2, 7)), true);
  assert.deepEqual(Array.from(demo.applied.at(-1)), new Array(12).fill(7));
  assert.deepEqual(h.updates, [2]);
});

test('delta frames before their mesh_info has loaded the face are dropped, later ones applied', async () => {
  const h = harness();
  await h.link.watch(null);
  const done = h.link.meshInfo(info('other', 3));
  assert.equal(h.link.delta(delta(1, 9)), false);
  const face = fakeFace('other', 3);
  (await nth(h, 0)).done.resolve(face);
  await done;
  assert.equal(h.link.ready, true);
  assert.equal(h.link.delta(delta(2, 4)), true);
  assert.deepEqual(Array.from(face.applied[0]), new Array(9).fill(4));
  assert.deepEqual(h.updates, [2]);
});

test('same face id with a new vertex count (a restarted server) is reloaded, not refused', async () => {
  const h = harness();
  const old = await liveOn(h, 'demo', 4);
  assert.equal(h.loads.length, 1, 'the first mesh_info of a stream matches what watch() loaded');
  const reconnected = h.link.meshInfo(info('demo', 6));

  assert.equal((await nth(h, 1)).current, null, 'a full reload: the loaded face cannot be the one');
  const fresh = fakeFace('demo', 6);
  (await nth(h, 1)).done.resolve(fresh);
  await reconnected;
  assert.deepEqual(h.errors, []);
  assert.equal(h.link.face, fresh);
  assert.equal(h.link.decoder.vertices, 6);
  assert.equal(h.link.delta(delta(3, 1)), true);
  assert.equal(fresh.applied[0].length, 18);
});

test('after a reconnect the geometry is re-checked: same count but new neutral positions', async () => {
  const h = harness();
  const old = await liveOn(h, 'demo', 4);
  // reconnect 1: the server kept the face; load() hands the current one back
  const again = h.link.meshInfo(info('demo', 4));
  assert.equal((await nth(h, 1)).current, old);
  (await nth(h, 1)).done.resolve(old);
  await again;
  assert.equal(h.link.face, old);
  // reconnect 2: same id and count, other positions
  const moved = h.link.meshInfo(info('demo', 4));
  const fresh = fakeFace('demo', 4, 0.5);
  (await nth(h, 2)).done.resolve(fresh);
  await moved;
  assert.equal(h.link.face, fresh);
  h.link.delta(delta(1, 2));
  assert.equal(old.applied.length, 0);
  assert.equal(fresh.applied.length, 1);
  assert.deepEqual(h.errors, []);
});

test('a failed re-check after a reconnect keeps streaming onto the face on screen', async () => {
  const h = harness();
  const face = await liveOn(h, 'demo', 4);
  const again = h.link.meshInfo(info('demo', 4));
  (await nth(h, 1)).done.reject(new Error('HTTP 503'));
  await again;
  assert.equal(h.link.ready, true);
  assert.equal(h.link.delta(delta(1, 1)), true);
  assert.equal(face.applied.length, 1);
  assert.match(h.errors[0], /HTTP 503/);
});

test('a vertex count that the loaded face still does not match is reported; frames are dropped', async () => {
  const h = harness();
  await h.link.watch(null);
  const done = h.link.meshInfo(info('demo', 5));
  const opDone = h.link.operator(operator(5));
  (await nth(h, 0)).done.resolve(fakeFace('demo', 4));
  await done;
  await opDone;
  assert.equal(h.errors.length, 1, 'one report, not a second one for the operator');
  assert.match(h.errors[0], /mesh_info says 5 vertices, the loaded face has 4/);
  assert.equal(h.link.ready, false);
  assert.equal(h.link.delta(delta(1, 1)), false);
  assert.equal(h.link.fap(fap(1, 1)), false);
});

test('a q16z frame still inflating when the face is switched never reaches the new face', async () => {
  const h = harness();
  const first = h.link.watch('a');
  const a = fakeFace('a', 4);
  (await nth(h, 0)).done.resolve(a);
  await first;
  await h.link.meshInfo(info('a', 4, { codec: 'q16z' }));
  assert.equal(h.link.delta(delta(10, 3, 'q16z')), true);
  await settle();
  assert.equal(h.inflates.length, 1);
  // the user picks face b (same vertex count): watch() loads it before the new stream starts
  const second = h.link.watch('b');
  const b = fakeFace('b', 4);
  (await nth(h, 1)).done.resolve(b);
  await second;
  assert.equal(h.link.face, b);
  h.inflates[0].resolve(new Uint8Array([3]));
  await settle();
  assert.equal(b.applied.length, 0, 'the old stream\'s frame was dropped');
  assert.equal(a.applied.length, 0);
  assert.equal(h.link.pendingDecodes, 0);
  assert.deepEqual(h.errors, []);
});

test('a mesh_info of an abandoned stream does not run after the switch', async () => {
  const h = harness();
  await h.link.watch(null);
  const stale = h.link.meshInfo(info('a', 4));
  const loadA = await nth(h, 0);
  const switched = h.link.watch('b'); // while a is loading; b is fetched after it
  loadA.done.resolve(fakeFace('a', 4));
  await stale;
  assert.equal(h.link.decoder, null, 'the abandoned mesh_info built nothing');
  const b = fakeFace('b', 4);
  (await nth(h, 1)).done.resolve(b);
  await switched;
  assert.equal(h.link.face, b);
  assert.equal(h.link.decoder, null, 'no decoder until the new stream says mesh_info');
  assert.equal(h.link.ready, false);
});

test('q16z frames beyond the decode limit are skipped, not queued', async () => {
  const h = harness();
  const a = await liveOn(h, 'a', 2, { codec: 'q16z' });
  for (let n = 0; n < 5; n += 1) h.link.delta(delta(n, n, 'q16z'));
  assert.equal(h.link.skipped, 2);
  for (let i = 0; i < 3; i += 1) {
    for (let tries = 0; h.inflates.length <= i && tries < 50; tries += 1) await settle();
    h.inflates[i].resolve(new Uint8Array([1]));
  }
  await settle();
  assert.equal(a.applied.length, 3);
  assert.equal(h.link.pendingDecodes, 0);
});

test('the error log keeps the most recent messages only', () => {
  const log = new ErrorLog();
  for (let i = 0; i < 250; i += 1) log.push(`e${i}`);
  const items = log.list();
  assert.equal(items.length, ERROR_LOG_LIMIT);
  assert.equal(items[0], `e${250 - ERROR_LOG_LIMIT}`);
  assert.equal(items.at(-1), 'e249');
  assert.equal(log.total, 250);
  items.push('not in the log');
  assert.equal(log.list().length, ERROR_LOG_LIMIT, 'list() is a copy');
  assert.throws(() => new ErrorLog(0), RangeError);
});

test('sameGeometry compares neutral positions and triangles exactly', () => {
  const face = fakeFace('a', 3);
  assert.equal(sameGeometry(face, { positions: face.neutral.slice(), indices: face.indices.slice() }), true);
  const moved = face.neutral.slice();
  moved[4] += 1e-6;
  assert.equal(sameGeometry(face, { positions: moved, indices: face.indices }), false);
  assert.equal(sameGeometry(face, { positions: face.neutral, indices: new Uint32Array([0, 2, 1]) }), false);
  assert.equal(sameGeometry(face, { positions: face.neutral.subarray(3), indices: face.indices }), false);
});
