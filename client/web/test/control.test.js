import { test } from 'node:test';
import assert from 'node:assert/strict';

import { sliderHint } from '../src/control.js';

test('the sliders say how to move them while the page only watches', () => {
  const text = sliderHint({ controlling: false, sourceLive: true, builtin: true });
  assert.match(text, /^Take control to move them\./);
  assert.match(text, /pauses the demo for everyone watching/);
});

test('the hint goes away once the page has control', () => {
  assert.equal(sliderHint({ controlling: true, sourceKind: 'panel', sourceLive: true, builtin: true }), null);
});

test('a live source that is not the demo is named as such, not as the demo', () => {
  const text = sliderHint({ controlling: false, sourceLive: true, builtin: false });
  assert.match(text, /^Take control to move them\./);
  assert.doesNotMatch(text, /demo/);
  assert.match(text, /Another source animates this session now, for everyone watching/);
});

test('a session without a source says who sees the sliders', () => {
  const text = sliderHint({ controlling: false, sourceLive: false });
  assert.match(text, /^Take control to move them\./);
  assert.match(text, /Everyone watching this session/);
});

test('while the camera is the source the sliders say to stop it', () => {
  assert.match(sliderHint({ controlling: false, sourceKind: 'capture', sourceLive: true }), /stop it/);
});
