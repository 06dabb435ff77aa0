// Browser capture: webcam → MediaPipe Face Mesh (run in this page, assets served by our own
// server) → FAPs with the Python tracker's math (fapmath.js) → sent as the session's source.
//
// The first frame with a face becomes the neutral face (the MPEG-4 neutral: relaxed, lips
// closed, eyes open); "Set neutral" takes the next one instead. With no face in view the page
// says so and sends nothing: the server's hold-and-decay policy decides what viewers see.

import { loadFapTable } from '../faps.js';
import { MAX_FAP_VALUE } from '../wire.js';
import { cameraBlocked, cameraFailure } from './camera_access.js';
import { FapTracker } from './fapmath.js';

const MEDIAPIPE_DIR = '/node_modules/@mediapipe/face_mesh/';
const HISTORY = 600;

function loadScript(src) {
  return new Promise((resolve, reject) => {
    const existing = document.querySelector(`script[data-src="${src}"]`);
    if (existing) {
      resolve();
      return;
    }
    const script = document.createElement('script');
    script.src = src;
    script.dataset.src = src;
    script.crossOrigin = 'anonymous';
    script.onload = () => resolve();
    script.onerror = () => reject(new Error(`cannot load ${src}`));
    document.head.append(script);
  });
}

async function loadJson(name) {
  const response = await fetch(new URL(`./${name}`, import.meta.url));
  if (!response.ok) throw new Error(`${name}: HTTP ${response.status}`);
  return response.json();
}

/** The semantics the FAPs are fitted under: the watched face's (mesh_info), else the
 *  server's default. */
function semanticsOf(app, model) {
  const said = app.semantics;
  return said && model.semantics[said] ? said : 'calibrated';
}

export class Capture {
  /**
   * @param {object} app the page (for its SourceStream)
   * @param {{start: HTMLButtonElement, neutral: HTMLButtonElement, stop: HTMLButtonElement,
   *          status: HTMLElement, video: HTMLVideoElement}} dom
   */
  constructor(app, dom) {
    this.app = app;
    this.dom = dom;
    this.state = 'off';
    this.tracker = null;
    this.faceMesh = null;
    this.stream = null;
    this.running = false;
    this.wantNeutral = true;
    this.counts = { frames: 0, faces: 0, noFace: 0, sent: 0, poseErrors: 0 };
    this.lastFaps = null;
    this.history = []; // [{t, n, opening, f3}] for tests and the status line
    this.number = 0;
    this.lastResultAt = 0;
    dom.start.addEventListener('click', () => this.start());
    dom.stop.addEventListener('click', () => this.stop());
    dom.neutral.addEventListener('click', () => { this.wantNeutral = true; });
    // Said before anyone presses the button: a friend on http://<lan-ip> should not have to.
    const blocked = this.blocked();
    if (blocked) this.setStatus(blocked, 'blocked');
  }

  /** Why this page cannot have the camera (camera_access.js), or null. */
  blocked() {
    return cameraBlocked({
      isSecureContext: globalThis.isSecureContext,
      mediaDevices: globalThis.navigator?.mediaDevices,
      location: globalThis.location,
    });
  }

  setStatus(text, state = this.state) {
    this.state = state;
    this.dom.status.textContent = text;
  }

  async start() {
    if (this.running) return;
    const blocked = this.blocked();
    if (blocked) {
      this.setStatus(blocked, 'blocked'); // nothing to load: the browser will refuse
      return;
    }
    this.dom.start.disabled = true;
    try {
      this.setStatus('loading the face tracker…', 'loading');
      const [table, map, model] = await Promise.all([
        loadFapTable(),
        loadJson('mediapipe_map.json'),
        loadJson('capture_model.json'),
      ]);
      // The model fit of docs/TRACKING.md §10: FAPs whose deformation of the demo face under
      // the server's semantics best matches all 468 landmarks (modelfit.js).
      this.tracker = new FapTracker(table, map, { model, semantics: semanticsOf(this.app, model) });
      await loadScript(`${MEDIAPIPE_DIR}face_mesh.js`);
      if (!this.faceMesh) {
        // eslint-disable-next-line no-undef
        this.faceMesh = new globalThis.FaceMesh({ locateFile: (file) => `${MEDIAPIPE_DIR}${file}` });
        // minDetectionConfidence is left at its default on purpose: with this build, setting it
        // rewrites the face detector's options without num_classes and the graph aborts
        // ("RET_CHECK failure ... options_.has_num_classes()").
        this.faceMesh.setOptions({
          maxNumFaces: 1,
          refineLandmarks: true, // 478 landmarks: the pupils 468/473 are FPs 3.6/3.5
          minTrackingConfidence: 0.5,
        });
        this.faceMesh.onResults((results) => this.onResults(results));
        await this.faceMesh.initialize();
      }
      this.setStatus('asking for the camera…', 'camera');
      this.stream = await navigator.mediaDevices.getUserMedia({
        video: { width: { ideal: 640 }, height: { ideal: 480 } },
        audio: false,
      });
      const video = this.dom.video;
      video.srcObject = this.stream;
      video.hidden = false;
      await video.play();
      this.wantNeutral = true;
      this.running = true;
      this.app.restartSource('capture');
      const accepted = await this.sourceAccepted();
      if (accepted !== 'live') {
        // Refused (a bad token, another source live) or not answered: tracking would send
        // nowhere, so say why instead of looking for a face.
        const detail = this.app.source?.detail ?? '';
        this.stop(`the server did not take this page as the source (${accepted ?? 'no connection'}` +
          `${detail ? `: ${detail}` : ''}); check the source token, or wait for the live source to stop`);
        return;
      }
      this.dom.stop.disabled = false;
      this.dom.neutral.disabled = false;
      this.setStatus('looking for a face…', 'running');
      this.loop();
    } catch (err) {
      this.setStatus(cameraFailure(err), 'failed');
      this.dom.start.disabled = false;
      this.stopStream();
    }
  }

  /** Wait (at most `timeoutMs`) until the server answered this page's source hello. The
   *  tracker's first frames hold the main thread for seconds (WebGL set-up in the face mesh);
   *  a socket that opens behind them sends its hello too late for the server's hello timeout
   *  (5 s), as happens over HTTPS, whose handshake takes a few round trips more. */
  async sourceAccepted(timeoutMs = 15000) {
    const deadline = performance.now() + timeoutMs;
    while (performance.now() < deadline) {
      const state = this.app.source?.state ?? null;
      if (state !== 'connecting' && state !== 'offline') return state;
      await new Promise((resolve) => { setTimeout(resolve, 50); });
    }
    return this.app.source?.state ?? null;
  }

  async loop() {
    const video = this.dom.video;
    while (this.running) {
      if (video.readyState >= 2 && video.videoWidth > 0) {
        try {
          await this.faceMesh.send({ image: video });
        } catch (err) {
          this.stop(`tracker error: ${err.message ?? err}`);
          return;
        }
      }
      await new Promise((resolve) => {
        if (video.requestVideoFrameCallback) video.requestVideoFrameCallback(() => resolve());
        else requestAnimationFrame(() => resolve());
      });
    }
  }

  onResults(results) {
    this.counts.frames += 1;
    const faces = results.multiFaceLandmarks;
    const video = this.dom.video;
    const width = video.videoWidth;
    const height = video.videoHeight;
    if (!faces || faces.length === 0) {
      this.counts.noFace += 1;
      this.setStatus('No face in view: nothing is sent', 'no-face');
      return;
    }
    this.counts.faces += 1;
    const landmarks = faces[0];
    if (this.wantNeutral) {
      try {
        const fapu = this.tracker.setNeutral(landmarks, width, height);
        this.wantNeutral = false;
        this.fapu0 = fapu;
      } catch (err) {
        this.setStatus(`neutral face not usable: ${err.message}`, 'running');
        return;
      }
    }
    let faps;
    try {
      faps = this.tracker.faps(landmarks, width, height);
    } catch (err) {
      this.counts.poseErrors += 1; // e.g. a degenerate head fit: skip the frame
      return;
    }
    for (const [n, v] of faps) {
      // a wild landmark frame must not become a protocol error (|value| ≤ 2^20, finite)
      if (!Number.isFinite(v) || Math.abs(v) > MAX_FAP_VALUE) faps.delete(n);
    }
    this.lastFaps = faps;
    const opening = -((faps.get(4) ?? 0) + (faps.get(5) ?? 0));
    const now = (performance.timeOrigin + performance.now()) / 1000;
    const frame = { n: this.number, t: now, f: faps };
    this.number += 1;
    const source = this.app.source;
    if (source && this.app.sourceKind === 'capture' && source.sendFrame(frame)) this.counts.sent += 1;
    this.history.push({ t: now, n: frame.n, opening, jaw: faps.get(3) ?? 0 });
    if (this.history.length > HISTORY) this.history.shift();
    this.setStatus(`face tracked: ${faps.size} FAPs, lips apart ${opening.toFixed(0)} (FAP 4+5)`, 'tracking');
  }

  stopStream() {
    if (this.stream) {
      for (const track of this.stream.getTracks()) track.stop();
      this.stream = null;
    }
    this.dom.video.hidden = true;
  }

  /** Stop the camera and give up the source; `failure` (a message) keeps state "failed". */
  stop(failure = null) {
    this.running = false;
    this.stopStream();
    if (this.app.source && this.app.sourceKind === 'capture') this.app.toggleSource();
    this.dom.start.disabled = false;
    this.dom.stop.disabled = true;
    this.dom.neutral.disabled = true;
    if (failure) this.setStatus(failure, 'failed');
    else this.setStatus('camera off', 'off');
  }

  snapshot() {
    return {
      state: this.state,
      status: this.dom.status.textContent,
      counts: { ...this.counts },
      neutralSet: this.tracker !== null && this.tracker.neutral !== null,
      fapu0: this.fapu0 ?? null,
      lastFaps: this.lastFaps ? Object.fromEntries(this.lastFaps) : null,
      history: this.history.slice(),
    };
  }
}
