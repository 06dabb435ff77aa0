import { test } from 'node:test';
import assert from 'node:assert/strict';
import { readFileSync } from 'node:fs';

import { FapState, sliderGroups, validateFapTable, validateSliderRanges } from '../src/faps.js';

const table = validateFapTable(JSON.parse(readFileSync(new URL('../src/fap_table.json', import.meta.url))));

test('the slider groups are MPEG-4 groups 2..10 and cover FAPs 3..68 once each', () => {
  const groups = sliderGroups(table);
  assert.deepEqual(groups.map((g) => g.group), [2, 3, 4, 5, 6, 7, 8, 9, 10]);
  const numbers = groups.flatMap((g) => g.faps.map((f) => f.number));
  assert.deepEqual(numbers, Array.from({ length: 66 }, (_, i) => i + 3));
  const jaw = table.faps[2];
  assert.equal(jaw.name, 'open_jaw');
  assert.equal(jaw.min, 0, 'open_jaw is unidirectional');
  assert.equal(table.visemes.length, 15);
  assert.equal(table.expressions.length, 7);
});

test('FapState sends integer-keyed maps, and a FAP put back to 0 once as 0', () => {
  const s = new FapState();
  s.set(3, 800);
  s.set(19, -100);
  let frame = s.nextFrame(1.5);
  assert.ok(frame.f instanceof Map);
  assert.deepEqual([...frame.f.entries()], [[3, 800], [19, -100]]);
  assert.equal(frame.n, 0);
  s.set(3, 0);
  frame = s.nextFrame(1.6);
  assert.deepEqual([...frame.f.entries()].sort((a, b) => a[0] - b[0]), [[3, 0], [19, -100]]);
  frame = s.nextFrame(1.7);
  assert.deepEqual([...frame.f.entries()], [[19, -100]]);
  assert.equal(frame.n, 2);
  s.setViseme(4);
  s.setExpression(1, 40);
  frame = s.nextFrame(1.8);
  assert.deepEqual(frame.vis, [4, 0, 63, 0]);
  assert.deepEqual(frame.exp, [1, 40, 0, 0, 0, 0]);
  s.neutral();
  frame = s.nextFrame(1.9);
  assert.deepEqual([...frame.f.entries()], [[19, 0]]);
  assert.equal(frame.vis, undefined);
  assert.throws(() => s.set(2, 1), RangeError);
  assert.throws(() => s.set(3, Number.NaN), RangeError);
});

const rangesFile = JSON.parse(readFileSync(new URL('../src/slider_ranges.json', import.meta.url)));

test('every low-level FAP has a default slider range inside its standard range', () => {
  const ranges = validateSliderRanges(rangesFile, table);
  assert.equal(ranges.size, 66);
  const jaw = ranges.get(3);
  assert.equal(jaw.min, 0);
  assert.ok(jaw.max < 3544 && jaw.max >= 600, `open_jaw's default range ends at ${jaw.max}`);
  for (const f of table.faps.slice(2)) {
    const { min, max } = ranges.get(f.number);
    assert.equal(Math.abs(min % f.quant_step), 0, `FAP ${f.number}: 0 is on the slider's grid`);
  }
});

test('a slider range past the standard one is refused, naming the FAP', () => {
  const broken = structuredClone(rangesFile);
  broken.ranges['3'] = [0, 5000];
  assert.throws(() => validateSliderRanges(broken, table), /FAP 3 0\.\.5000 is not within 0\.\.4320/);
  delete broken.ranges['3'];
  assert.throws(() => validateSliderRanges(broken, table), /FAP 3 has none/);
});
