import { test } from 'node:test';
import assert from 'node:assert/strict';

import { FrameStats } from '../src/stats.js';
import { Backoff } from '../src/backoff.js';

test('frame-number gaps count as drops; a restart of the numbering does not', () => {
  const s = new FrameStats();
  s.frame(0, 10, 100);
  s.frame(33, 11, 100);
  s.frame(66, 14, 100); // 12, 13 lost
  assert.equal(s.drops, 2);
  s.frame(99, 0, 100); // server restarted its numbering
  s.frame(132, 1, 100);
  assert.equal(s.drops, 2);
  s.resetSequence();
  s.frame(165, 50, 100);
  assert.equal(s.drops, 2, 'the first frame after a reconnect is never a gap');
});

test('a source change starts a new numbering: the jump to the next source is no drop', () => {
  const s = new FrameStats();
  s.frame(0, 40, 100); // the page's own frames
  s.frame(33, 42, 100); // 41 lost
  s.resetSequence(); // status: the page released control, the demo resumes
  s.frame(66, 2611, 100); // the demo counts by its clock
  s.frame(99, 2613, 100); // 2612 lost
  assert.equal(s.drops, 2);
});

test('rates count the last second only', () => {
  const s = new FrameStats();
  for (let i = 0; i < 30; i += 1) s.frame(i * 33.3, i, 10);
  assert.equal(s.snapshot(999).inPerSec, 30);
  assert.equal(s.snapshot(1500).inPerSec, 14); // frames 16..29 are within (500, 1500]
  assert.equal(s.snapshot(5000).inPerSec, 0);
  s.render(10);
  assert.equal(s.snapshot(20).renderedPerSec, 1);
});

test('bytes per frame and smoothed latency', () => {
  const s = new FrameStats();
  s.frame(0, 0, 1000, 5000); // the held pose a joining viewer gets first: not a latency
  s.frame(1, 1, 1000, 10);
  s.frame(2, 2, 3000, 20);
  const snap = s.snapshot(3);
  assert.equal(snap.bytesPerFrame, 3000);
  assert.equal(snap.meanBytesPerFrame, 5000 / 3);
  assert.ok(snap.latencyMs > 10 && snap.latencyMs < 20);
});

test('back-off grows, caps, jitters within bounds and resets', () => {
  const b = new Backoff({ initial: 0.5, maximum: 4, factor: 2, jitter: 0.5, random: () => 0 });
  assert.deepEqual([b.next(), b.next(), b.next(), b.next(), b.next()], [0.5, 1, 2, 4, 4]);
  b.reset();
  assert.equal(b.next(), 0.5);
  const j = new Backoff({ initial: 1, jitter: 0.5, random: () => 1 });
  assert.equal(j.next(), 0.5, 'full jitter shortens by at most the jitter fraction');
  assert.throws(() => new Backoff({ initial: 0 }), RangeError);
});
