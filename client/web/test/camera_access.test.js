// The plain-words camera messages: not a secure context, no camera API, and getUserMedia's
// failures (permission denied, no camera, camera busy).
import { test } from 'node:test';
import assert from 'node:assert/strict';

import { cameraBlocked, cameraFailure } from '../src/capture/camera_access.js';

const lan = { protocol: 'http:', host: '192.168.1.20:8765', pathname: '/', search: '?session=demo' };

test('an http page on a LAN address says to open it over https or serve with TLS', () => {
  const said = cameraBlocked({ isSecureContext: false, mediaDevices: undefined, location: lan });
  assert.match(said, /only on https:\/\/ pages or on localhost/);
  assert.match(said, /this page is http:\/\/192\.168\.1\.20:8765/);
  assert.match(said, /Open https:\/\/192\.168\.1\.20:8765\/\?session=demo/);
  assert.match(said, /`facecast serve --tls-self-signed`/);
});

test('a secure page with a camera API is not blocked', () => {
  const secure = { ...lan, protocol: 'https:' };
  assert.equal(cameraBlocked({ isSecureContext: true, mediaDevices: {}, location: secure }), null);
});

test('a secure page without a camera API says which browsers have one', () => {
  const said = cameraBlocked({ isSecureContext: true, mediaDevices: undefined, location: lan });
  assert.match(said, /no camera access/);
});

test('getUserMedia failures say what to do', () => {
  assert.match(cameraFailure({ name: 'NotAllowedError', message: 'Permission denied' }), /permission denied: allow the camera/);
  assert.match(cameraFailure({ name: 'NotFoundError', message: 'Requested device not found' }), /No camera found/);
  assert.match(cameraFailure({ name: 'NotReadableError', message: 'Could not start video source' }), /another program or tab/);
  assert.equal(cameraFailure(new Error('cannot load x.js')), 'capture failed: cannot load x.js');
});
