// A dropped head becomes one upload: its parts sorted, an id chosen, its progress in words.
import { test } from 'node:test';
import assert from 'node:assert/strict';

import { faceIdFor, progressText, sortFiles } from '../src/upload.js';

const named = (...names) => names.map((name) => ({ name }));

test('an OBJ with its material and an FDP sorts into the upload parts', () => {
  const parts = sortFiles(named('Head.OBJ', 'head.mtl', 'skin.JPG', 'head.fdp.json'));
  assert.equal(parts.mesh.name, 'Head.OBJ');
  assert.equal(parts.fdp.name, 'head.fdp.json');
  assert.deepEqual(parts.materials.map((f) => f.name), ['head.mtl', 'skin.JPG']);
  const glb = sortFiles(named('scan.glb'));
  assert.equal(glb.fdp, null);
  assert.deepEqual(glb.materials, []);
});

test('what cannot be one head is refused with what to drop', () => {
  assert.throws(() => sortFiles(named('skin.png')), /no mesh/);
  assert.throws(() => sortFiles(named('a.obj', 'b.glb')), /2 meshes/);
  assert.throws(() => sortFiles(named('a.obj', 'a.json', 'b.json')), /at most one FDP/);
  assert.throws(() => sortFiles(named('a.obj', 'notes.docx')), /notes\.docx: not a mesh/);
});

test('a face id comes from the file name and never takes one in use', () => {
  assert.equal(faceIdFor('My Head (v2).obj', new Set()), 'My_Head_v2_');
  assert.equal(faceIdFor('C:\\scans\\head.glb', new Set(['head', 'head-2'])), 'head-3');
  assert.equal(faceIdFor('.obj', new Set()), 'face');
});

test('progress reads as words and a percentage', () => {
  assert.equal(progressText('loading', { stage: 'orient', done: 3, total: 24 }), 'finding the face 13 %');
  assert.equal(progressText('loading', { stage: 'queued' }), 'waiting for a free loader');
  assert.equal(progressText('ready', {}), 'ready');
  assert.equal(progressText('failed', {}, 'no face found'), 'failed: no face found');
});
