// The reconnecting viewer/source sockets against a scripted fake WebSocket: when the back-off
// starts afresh, and which close codes end the retrying.
import { test, mock } from 'node:test';
import assert from 'node:assert/strict';

import { Backoff } from '../src/backoff.js';
import { SourceStream, ViewerStream, isFatalClose } from '../src/stream.js';
import { SUBPROTOCOL, encodeMessage } from '../src/wire.js';

/** A WebSocket the test plays the server of. */
class FakeSocket {
  constructor(url, protocol) {
    this.url = url;
    this.requested = protocol;
    this.protocol = '';
    this.readyState = 0;
    this.sent = [];
    this.closedWith = null;
  }

  send(bytes) {
    this.sent.push(bytes);
  }

  close(code) {
    this.closedWith = code;
    this.readyState = 3;
  }

  // --- the server's side ---
  accept() {
    this.protocol = SUBPROTOCOL;
    this.readyState = 1;
    this.onopen?.();
  }

  receive(msg) {
    const bytes = encodeMessage(msg);
    this.onmessage?.({ data: bytes.buffer.slice(bytes.byteOffset, bytes.byteOffset + bytes.byteLength) });
  }

  drop(code, reason = '') {
    this.readyState = 3;
    this.onclose?.({ code, reason });
  }
}

const MESH_INFO = { type: 'mesh_info', mesh: 'demo', vertices: 4, codec: 'f32', step: 0.001, bbox_diagonal: 1 };
const DELTA = { type: 'delta', n: 1, t_srv: 1, codec: 'f32', d: new Uint8Array(4 * 3 * 4) };
const FULL = { type: 'error', code: 1013, message: 'server full' };

/** A viewer on fake sockets with a fake clock (ms); `sockets` lists every connection it opened. */
function viewer({ compact = false } = {}) {
  const sockets = [];
  const clock = { ms: 0 };
  const states = [];
  const received = [];
  const stream = new ViewerStream(
    'ws://test/ws/viewer',
    { session: 'demo', codec: 'f32', compact },
    {
      onState: (state, detail) => states.push([state, detail]),
      onDelta: (msg) => received.push(msg),
      onFap: (msg) => received.push(msg),
    },
    {
      backoff: new Backoff({ initial: 0.25, maximum: 10, factor: 2, jitter: 0, random: () => 0 }),
      connect: (url, protocol) => {
        const ws = new FakeSocket(url, protocol);
        sockets.push(ws);
        return ws;
      },
      now: () => clock.ms,
    },
  );
  return { stream, sockets, clock, states, received };
}

/** Let the pending retry timer fire (the mocked setTimeout). */
function retry(v) {
  const before = v.sockets.length;
  mock.timers.tick(60_000);
  assert.equal(v.sockets.length, before + 1, 'the retry opened a new connection');
  return v.sockets.at(-1);
}

test('a server that sends mesh_info and then refuses does not reset the back-off', (t) => {
  mock.timers.enable({ apis: ['setTimeout'] });
  t.after(() => mock.timers.reset());
  const v = viewer();
  v.stream.start();
  let ws = v.sockets[0];
  const delays = [];
  for (let i = 0; i < 6; i += 1) {
    ws.accept();
    ws.receive(MESH_INFO); // what a full server does: mesh_info, error 1013, close
    ws.receive(FULL);
    v.clock.ms += 20;
    ws.drop(1013, 'server full');
    delays.push(/retry in ([\d.]+) s/.exec(v.states.at(-1)[1])[1]);
    ws = retry(v);
  }
  assert.deepEqual(delays, ['0.3', '0.5', '1.0', '2.0', '4.0', '8.0'], 'the delay keeps growing');
  assert.equal(v.stream.backoff.attempt, 6);
  v.stream.stop();
});

test('a link that carried frames starts the back-off afresh after a loss', (t) => {
  mock.timers.enable({ apis: ['setTimeout'] });
  t.after(() => mock.timers.reset());
  const v = viewer();
  v.stream.start();
  let ws = v.sockets[0];
  for (let i = 0; i < 3; i += 1) { // three refused attempts: attempt 3
    ws.accept();
    ws.receive(MESH_INFO);
    ws.drop(1013, 'server full');
    ws = retry(v);
  }
  assert.equal(v.stream.backoff.attempt, 3);
  ws.accept();
  ws.receive(MESH_INFO);
  ws.receive(DELTA);
  assert.equal(v.received.length, 1);
  ws.drop(1006);
  assert.equal(v.stream.backoff.attempt, 1, 'reset by the delta, then one attempt for this loss');
  assert.match(v.states.at(-1)[1], /retry in 0\.3 s/);
  v.stream.stop();
});

test('compact fap frames count as carried frames too', (t) => {
  mock.timers.enable({ apis: ['setTimeout'] });
  t.after(() => mock.timers.reset());
  const v = viewer({ compact: true });
  v.stream.start();
  let ws = v.sockets[0];
  ws.accept();
  ws.receive({ ...MESH_INFO, compact: true });
  ws.drop(1013);
  ws = retry(v);
  ws.accept();
  ws.receive({ ...MESH_INFO, compact: true });
  ws.receive({ type: 'fap', n: 7, f: { 3: 100 } });
  ws.drop(1006);
  assert.equal(v.stream.backoff.attempt, 1);
  v.stream.stop();
});

test('a link that stayed up for a while without frames also resets the back-off', (t) => {
  mock.timers.enable({ apis: ['setTimeout'] });
  t.after(() => mock.timers.reset());
  const v = viewer();
  v.stream.start();
  let ws = v.sockets[0];
  ws.accept();
  ws.receive(MESH_INFO);
  ws.drop(1013);
  ws = retry(v);
  ws.accept();
  ws.receive(MESH_INFO);
  ws.drop(1013);
  assert.equal(v.stream.backoff.attempt, 2);
  ws = retry(v);
  ws.accept();
  ws.receive(MESH_INFO); // a session with no source: no frames, but the link holds
  v.clock.ms += 60_000;
  ws.drop(1001, 'server shutting down');
  assert.equal(v.stream.backoff.attempt, 1);
  v.stream.stop();
});

test('a source that was welcomed and dropped at once keeps backing off', (t) => {
  mock.timers.enable({ apis: ['setTimeout'] });
  t.after(() => mock.timers.reset());
  const sockets = [];
  const clock = { ms: 0 };
  const source = new SourceStream(
    'ws://test/ws/source',
    { session: 'demo', fps: 30 },
    {},
    {
      backoff: new Backoff({ initial: 0.25, jitter: 0 }),
      connect: (url, protocol) => {
        const ws = new FakeSocket(url, protocol);
        sockets.push(ws);
        return ws;
      },
      now: () => clock.ms,
    },
  );
  source.start();
  for (let i = 0; i < 3; i += 1) {
    const ws = sockets.at(-1);
    ws.accept();
    ws.receive({ type: 'welcome', session: 'demo', max_fps: 60 });
    assert.equal(source.ready, true);
    ws.drop(1006);
    mock.timers.tick(60_000);
  }
  assert.equal(source.backoff.attempt, 3);
  const ws = sockets.at(-1);
  ws.accept();
  ws.receive({ type: 'welcome', session: 'demo', max_fps: 60 });
  clock.ms += 60_000;
  ws.drop(1006);
  assert.equal(source.backoff.attempt, 1);
  source.stop();
});

test('close codes that a retry cannot cure end the retrying', (t) => {
  mock.timers.enable({ apis: ['setTimeout'] });
  t.after(() => mock.timers.reset());
  for (const code of [1002, 1003, 1007, 1008, 1009, 4000, 4403, 4999]) {
    assert.equal(isFatalClose(code), true, `${code} is fatal`);
    const v = viewer();
    v.stream.start();
    v.sockets[0].accept();
    v.sockets[0].drop(code, 'no');
    assert.equal(v.stream.state, 'failed', `after ${code}`);
    mock.timers.tick(60_000);
    assert.equal(v.sockets.length, 1, `no retry after ${code}`);
  }
  for (const code of [1000, 1001, 1006, 1011, 1013, 3000, 5000]) {
    assert.equal(isFatalClose(code), false, `${code} is worth a retry`);
    const v = viewer();
    v.stream.start();
    v.sockets[0].drop(code);
    assert.equal(v.stream.state, 'retrying', `after ${code}`);
    retry(v);
    v.stream.stop();
  }
});

test('stop() says bye and closes normally; a late close event is ignored', () => {
  const v = viewer();
  v.stream.start();
  const ws = v.sockets[0];
  ws.accept();
  assert.equal(ws.sent.length, 1, 'the hello');
  v.stream.stop();
  assert.equal(ws.closedWith, 1000);
  assert.equal(ws.sent.length, 2, 'the bye');
  ws.drop(1000);
  assert.equal(v.stream.state, 'offline');
});

test('a mesh_info that does not answer the hello closes the link as a fault, with a code a browser may send', () => {
  for (const [compact, info, code] of [
    [false, { ...MESH_INFO, compact: true }, 4002], // deltas would never come
    [true, MESH_INFO, 4002],
    [false, { ...MESH_INFO, codec: 'q16' }, 4007], // frames it cannot decode
  ]) {
    const v = viewer({ compact });
    v.stream.start();
    const ws = v.sockets[0];
    ws.accept();
    ws.receive(info);
    assert.equal(ws.closedWith, code);
    assert.ok(isFatalClose(code), 'no retry against the same answer');
    assert.equal(v.stream.info, null);
    v.stream.stop();
  }
  // a compact viewer receives no deltas: its codec is not checked
  const v = viewer({ compact: true });
  v.stream.start();
  v.sockets[0].accept();
  v.sockets[0].receive({ ...MESH_INFO, codec: 'q16', compact: true });
  assert.equal(v.sockets[0].closedWith, null);
  v.stream.stop();
});
