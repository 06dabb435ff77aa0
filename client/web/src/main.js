// facecast in the browser: watch a session, puppeteer it, inspect weights, capture a webcam.

import { api } from './api.js';
import { ControlPanel, sliderHint } from './control.js';
import { ErrorLog, FaceLink, sameGeometry } from './face_link.js';
import { loadFapTable, loadSliderRanges } from './faps.js';
import { fillUniform, weightsToColors } from './heatmap.js';
import { hudText } from './hud.js';
import { OwnFace } from './own_face.js';
import { PointEditor } from './points.js';
import { FrameStats } from './stats.js';
import { SourceStream, ViewerStream, wsUrl } from './stream.js';
import { FaceModel, loadTexture, Viewer } from './viewer.js';

const SOURCE_FPS = 30;
const SOURCE_HEARTBEAT_MS = 1000;
const SESSION_REFRESH_MS = 5000;

const $ = (id) => document.getElementById(id);

function nowSeconds() {
  return (performance.timeOrigin + performance.now()) / 1000;
}

function option(value, text) {
  const o = document.createElement('option');
  o.value = value;
  o.textContent = text;
  return o;
}

class App {
  constructor() {
    this.params = new URLSearchParams(window.location.search);
    this.viewer = new Viewer($('view'));
    this.stats = new FrameStats();
    this.viewer.onRender = (t) => this.stats.render(t);
    this.points = new PointEditor(this.viewer, {
      onDrop: (label, vertex) => this.ownFace.moved(label, vertex),
      onSelect: (label) => { $('feature-point').value = label; },
    });
    this.viewer.onFlush = () => this.points.update();
    this.meshMeta = null;
    this.link = new FaceLink({
      load: (id, current) => this.loadMesh(id, current),
      report: (text) => this.reportError(text),
      onInfo: (msg) => this.onMeshInfo(msg),
      onUpdate: (ms, number) => this.noteUpdate(ms, number),
    });
    this.stream = null;
    this.source = null;
    this.connState = 'offline';
    this.lastFrame = null;
    this.lastStatus = null;
    this.updateMs = null;
    this.errors = new ErrorLog();
    this.heatmap = { fp: null, nonZero: 0, max: 0 };
    this.findings = null;
    this.sendTimer = null;
    this.lastSend = 0;
    this.capture = null;
    this.semantics = null; // mesh_info.semantics of the face watched (null: not yet said)
    this.sessionList = null; // /api/sessions, as last fetched
    this.panelEnabled = false; // the sliders are this session's source
  }

  /** The face on screen (a FaceModel) and its id; the link decides when they change. */
  get face() {
    return this.link.face;
  }

  get meshId() {
    return this.link.meshId;
  }

  async init() {
    const table = await loadFapTable();
    const ranges = await loadSliderRanges(table);
    this.panel = new ControlPanel(
      table,
      {
        sliders: $('sliders'),
        viseme: $('viseme'),
        expression: $('expression'),
        intensity: $('expression-intensity'),
        neutral: $('neutral'),
        fullRange: $('full-range'),
      },
      () => this.scheduleSend(),
      ranges,
    );
    this.setPanelEnabled(false);
    $('become-source').addEventListener('click', () => this.toggleSource());
    $('feature-point').addEventListener('change', (e) => {
      this.showWeights(e.target.value || null).catch((err) => this.reportError(err.message));
    });
    for (const id of ['session', 'mesh', 'codec', 'compact']) {
      $(id).addEventListener('change', () => this.watch().catch((err) => this.reportError(err.message)));
    }
    this.ownFace = new OwnFace(this, {
      drop: $('drop'),
      stage: $('stage'),
      files: $('face-files'),
      edit: $('edit-points'),
      status: $('upload-status'),
      editStatus: $('edit-status'),
      save: $('save-fdp'),
      discard: $('discard-fdp'),
    });
    const token = this.params.get('token');
    if (token) $('token').value = token;
    api.token = () => $('token').value || $('admin-token').value || null;
    api.adminToken = () => $('admin-token').value || null;
    $('codec').value = this.params.get('codec') ?? 'q16z';
    $('compact').checked = this.params.get('compact') === '1';
    setInterval(() => this.updateHud(), 250);
    setInterval(() => this.refreshSessions(), SESSION_REFRESH_MS);
    await this.loadLists();
    await this.watch();
    if (token !== null || this.params.get('source') === '1') this.toggleSource();
    const { Capture } = await import('./capture/capture.js');
    this.capture = new Capture(this, {
      start: $('capture-start'),
      neutral: $('capture-neutral'),
      stop: $('capture-stop'),
      status: $('capture-status'),
      video: $('capture-video'),
    });
  }

  /** Fill the session and face pickers (/api/sessions and /api/meshes return lists). */
  async loadLists() {
    const [sessions, meshes] = await Promise.all([api.sessions(), api.meshes()]);
    this.fillSessions(sessions);
    const meshSelect = $('mesh');
    meshSelect.replaceChildren();
    for (const m of meshes) {
      const size = m.state === 'ready' ? `${m.vertex_count} vertices` : m.state;
      meshSelect.append(option(m.id, `${m.id} (${size})`));
    }
    const wantMesh = this.params.get('mesh');
    if (wantMesh) meshSelect.value = wantMesh;
  }

  /** Session options, keeping the current choice (or the URL's, or "demo") selected. */
  fillSessions(sessions) {
    this.sessionList = sessions;
    const select = $('session');
    const want = select.value || this.params.get('session') || 'demo';
    select.replaceChildren();
    for (const s of sessions) {
      select.append(option(s.id, `${s.id}${s.source_present ? ' ● live' : ''}`));
    }
    // A session that does not exist yet is created by the first viewer or source to join it.
    if (![...select.options].some((o) => o.value === want)) select.append(option(want, `${want} (new)`));
    select.value = want;
    if (this.panel) this.showSliderHint();
  }

  async refreshSessions() {
    try {
      this.fillSessions(await api.sessions());
    } catch (err) {
      console.warn(`facecast: ${err.message}`); // the viewer stream reports outages itself
    }
  }

  /** (Re)start watching the selected session with the selected face. */
  async watch() {
    if (this.stream) this.stream.stop();
    this.stream = null;
    const session = $('session').value;
    const mesh = $('mesh').value || null;
    this.stats.resetSequence();
    const loading = this.link.watch(mesh);
    const generation = this.link.generation;
    await loading;
    if (generation !== this.link.generation) return; // another change superseded this one
    this.stream = new ViewerStream(
      wsUrl('/ws/viewer'),
      { session, mesh, codec: $('codec').value, compact: $('compact').checked, token: $('token').value || null },
      {
        onMeshInfo: (msg) => this.link.meshInfo(msg),
        onOperator: (msg) => this.link.operator(msg),
        onDelta: (msg, bytes) => this.onDelta(msg, bytes),
        onFap: (msg, bytes) => this.onFap(msg, bytes),
        onStatus: (msg) => this.onStatus(msg),
        onError: (msg) => this.onServerError(msg),
        onState: (state, detail) => this.onConnState(state, detail),
      },
    );
    this.stream.start();
    if (this.source) this.restartSource(this.sourceKind);
  }

  /**
   * Fetch face `id` and show it; resolves to its FaceModel. Given `current` (the face of that id
   * on screen), only the geometry is fetched, and `current` is kept when it is unchanged.
   */
  async loadMesh(id, current = null) {
    let geometry;
    let meta;
    if (current) {
      geometry = await api.geometry(id);
      if (sameGeometry(current, geometry)) return current;
      meta = await api.mesh(id);
    } else {
      [geometry, meta] = await Promise.all([api.geometry(id), api.mesh(id)]);
    }
    const face = new FaceModel(geometry);
    // a face without its texture is still a face: show it, and say why the image is missing
    if (geometry.texture) {
      try {
        face.texture = await loadTexture(await api.texture(id));
      } catch (err) {
        this.reportError(`texture of ${id}: ${err.message}`);
      }
    }
    this.meshMeta = meta;
    this.viewer.setFace(face);
    this.heatmap = { fp: null, nonZero: 0, max: 0 };
    this.fillFeaturePoints(meta, geometry);
    this.ownFace.faceShown(id, meta);
    this.loadFindings(id);
    return face;
  }

  /** An upload is ready: list it, pick it, watch it. */
  async showUploaded(id) {
    await this.loadLists();
    $('mesh').value = id;
    await this.watch();
  }

  /** The face on screen changed on the server (a new FDP): load it again and watch it. */
  async reloadFace() {
    this.link.forget();
    await this.watch();
  }

  fillFeaturePoints(meta, geometry) {
    const select = $('feature-point');
    select.replaceChildren(option('', 'off (skin colour)'));
    // /api/meshes/{id} lists [{label, vertex, description}]; the geometry map has {label: vertex}
    const described = new Map((meta.feature_points ?? []).map((p) => [p.label, p.description]));
    const labels = described.size ? [...described.keys()] : Object.keys(geometry.featurePoints ?? {});
    labels.sort((a, b) => {
      const [ga, ia] = a.split('.').map(Number);
      const [gb, ib] = b.split('.').map(Number);
      return ga - gb || ia - ib; // "2.10" after "2.9": never a string sort
    });
    for (const label of labels) {
      const text = described.get(label);
      select.append(option(label, text ? `${label} — ${text}` : label));
    }
  }

  async loadFindings(id) {
    const list = $('findings');
    list.replaceChildren();
    try {
      const report = await api.check(id);
      const findings = report.findings ?? report;
      this.findings = findings;
      $('findings-count').textContent = `(${findings.length})`;
      for (const f of findings) {
        const li = document.createElement('li');
        li.className = f.severity ?? '';
        const point = f.point && typeof f.point === 'object' ? `${f.point.group}.${f.point.index}` : f.point;
        const where = [point ? `FP ${point}` : '', f.vertex !== null && f.vertex !== undefined ? `vertex ${f.vertex}` : '']
          .filter(Boolean).join(', ');
        li.textContent = `${f.severity ?? 'note'} ${f.code ?? ''}${where ? ` (${where})` : ''}: ${f.message}`;
        if (f.fix) li.title = `fix: ${f.fix}`;
        list.append(li);
      }
    } catch (err) {
      this.findings = null;
      $('findings-count').textContent = '(unavailable)';
      console.warn(`facecast: ${err.message}`);
    }
  }

  async showWeights(fp) {
    if (!this.face) return;
    if (fp === null) {
      fillUniform(this.face.vertexColors);
      this.heatmap = { fp: null, nonZero: 0, max: 0 };
      $('heatmap-status').textContent = '';
      this.face.colorsChanged();
      this.viewer.showHeatmap(false);
    } else {
      this.paintWeights(fp, await api.weights(this.meshId, fp));
    }
  }

  /** Show `weights` ((V,) float32) of feature point `fp` as the heat-map; {max, nonZero}. */
  paintWeights(fp, weights, draft = false) {
    if (weights.length !== this.face.vertexCount) {
      throw new Error(`weights of ${fp}: ${weights.length} values for ${this.face.vertexCount} vertices`);
    }
    const { max, nonZero } = weightsToColors(weights, this.face.vertexColors);
    this.heatmap = { fp, nonZero, max, draft };
    $('feature-point').value = fp;
    $('heatmap-status').textContent = `${fp}${draft ? ' (draft)' : ''}: ${nonZero} vertices influenced, max weight ${max.toFixed(3)}`;
    this.face.colorsChanged();
    this.viewer.showHeatmap(true);
    return { max, nonZero };
  }

  /** mesh_info was applied (the right face is loaded, the decoder built): frames may follow. */
  onMeshInfo(msg) {
    if ($('mesh').value !== msg.mesh) $('mesh').value = msg.mesh;
    this.stats.codec = msg.compact ? 'compact (fap)' : msg.codec;
    this.semantics = msg.semantics ?? 'standard'; // what the in-page tracker fits under
    this.stats.resetSequence();
  }

  /** Server-send → page latency (delta frames); compact fap frames only carry the source's
   *  capture time, so theirs is source → page (meaningful when the clocks agree). */
  latencyOf(msg) {
    const t = typeof msg.t_srv === 'number' ? msg.t_srv : msg.t;
    return typeof t === 'number' ? (nowSeconds() - t) * 1000 : null;
  }

  onDelta(msg, bytes) {
    const received = performance.now();
    const latency = this.latencyOf(msg);
    if (this.link.delta(msg)) this.stats.frame(received, msg.n, bytes.byteLength, latency);
  }

  onFap(msg, bytes) {
    const received = performance.now();
    const latency = this.latencyOf(msg);
    // fap frames before the operator mean nothing yet
    if (this.link.fap(msg)) this.stats.frame(received, msg.n, bytes.byteLength, latency);
  }

  noteUpdate(ms, number) {
    this.updateMs = this.updateMs === null ? ms : 0.9 * this.updateMs + 0.1 * ms;
    this.lastFrame = number;
    this.viewer.requestRender();
  }

  onStatus(msg) {
    this.lastStatus = msg;
    // the source came or went: the next one numbers its frames its own way (PROTOCOL.md §3.7)
    this.stats.resetSequence();
    const text = msg.source
      ? `source live, ${msg.fps_in.toFixed(1)} fps in${msg.viewers !== undefined ? `, ${msg.viewers} viewers` : ''}`
      : 'no source: the face rests';
    $('source-status').textContent = msg.message ? `${text} (${msg.message})` : text;
    this.showSliderHint();
    this.refreshSessions(); // whether the source now is the server's demo: the list says
  }

  onConnState(state, detail) {
    this.connState = state;
    const pill = $('conn-state');
    pill.textContent = state;
    pill.className = `pill ${state}`;
    if (state === 'retrying' || state === 'failed') {
      this.link.lost();
      this.stats.resetSequence();
      this.banner(`viewer ${state}: ${detail}`);
    } else if (state === 'live') {
      this.banner(null);
    }
  }

  /**
   * The server's `error` before it closes. 1001 (the server going away: a restart, a drain) is
   * a notice the reconnect answers (PROTOCOL.md §5), not a fault of this page or its user.
   */
  onServerError(msg) {
    const text = `server: ${msg.message} (${msg.code})`;
    if (msg.code === 1001) {
      console.info(`facecast: ${text}`);
      this.banner(text);
    } else {
      this.reportError(text);
    }
  }

  banner(text) {
    const b = $('banner');
    b.hidden = !text;
    b.textContent = text ?? '';
  }

  reportError(text) {
    this.errors.push(text);
    console.warn(`facecast: ${text}`);
    this.banner(text);
  }

  // --- being a source -------------------------------------------------------------------
  /** Enable the sliders (this page is the session's source) or not, and say why not. */
  setPanelEnabled(enabled) {
    this.panel.setEnabled(enabled);
    this.panelEnabled = enabled;
    this.showSliderHint();
  }

  showSliderHint() {
    const session = $('session').value;
    const live = this.lastStatus ? this.lastStatus.source : false;
    const listed = this.sessionList?.find((s) => s.id === session);
    // the list says whether the source is the server's own demo; "demo" is its session
    const builtin = listed?.source ? listed.source.builtin === true : session === 'demo';
    const text = sliderHint({
      controlling: Boolean(this.panelEnabled),
      sourceKind: this.source ? this.sourceKind : null,
      sourceLive: Boolean(live),
      builtin,
    });
    const hint = $('slider-hint');
    hint.hidden = text === null;
    hint.textContent = text ?? '';
  }

  /** Take control of the session as its source (or give it back). */
  toggleSource() {
    if (this.source) {
      this.source.stop();
      this.source = null;
      this.setPanelEnabled(false);
      $('become-source').textContent = 'Take control';
      $('control-status').textContent = 'viewing only';
      return;
    }
    this.restartSource();
    $('become-source').textContent = 'Release control';
  }

  restartSource(kind = 'panel') {
    if (this.source) this.source.stop();
    this.sourceKind = kind;
    this.setPanelEnabled(false); // until the server's welcome
    const session = $('session').value;
    this.source = new SourceStream(
      wsUrl('/ws/source'),
      { session, fps: SOURCE_FPS, token: $('token').value || null },
      {
        onWelcome: () => {
          $('control-status').textContent = `source of session ${session} (${kind})`;
          this.setPanelEnabled(kind === 'panel');
          if (kind === 'panel') this.sendNow();
        },
        onError: (msg) => {
          $('control-status').textContent = `refused: ${msg.message}`;
        },
        onState: (state, detail) => {
          if (state === 'live') return;
          this.setPanelEnabled(false);
          const status = $('control-status');
          // keep the server's reason ("refused: …") rather than the bare close code
          if (state === 'failed' && status.textContent.startsWith('refused')) return;
          if (state !== 'connecting') status.textContent = `source ${state} ${detail}`;
        },
      },
    );
    this.source.start();
    if (!this.heartbeat) {
      this.heartbeat = setInterval(() => {
        if (this.source && this.sourceKind === 'panel' && performance.now() - this.lastSend > SOURCE_HEARTBEAT_MS) this.sendNow();
      }, SOURCE_HEARTBEAT_MS / 2);
    }
  }

  /** Panel edits are sent at most SOURCE_FPS times a second; the last edit always goes out. */
  scheduleSend() {
    if (this.sendTimer !== null) return;
    const wait = Math.max(0, 1000 / SOURCE_FPS - (performance.now() - this.lastSend));
    this.sendTimer = setTimeout(() => {
      this.sendTimer = null;
      this.sendNow();
    }, wait);
  }

  sendNow() {
    if (!this.source || this.sourceKind !== 'panel') return;
    this.lastSend = performance.now();
    this.source.sendFrame(this.panel.state.nextFrame(nowSeconds()));
  }

  updateHud() {
    const s = this.stats.snapshot(performance.now());
    const extra = { state: this.connState, mode: this.link.mode, updateMs: this.updateMs };
    $('hud').textContent = hudText(s, extra);
  }

  /** State for the browser tests (window.__facecast). */
  snapshot() {
    const info = this.link.info;
    return {
      ready: this.link.ready,
      session: $('session').value,
      mesh: this.link.meshId,
      mode: this.link.mode,
      connection: this.connState,
      info: info ? { vertices: info.vertices, codec: info.codec, step: info.step, compact: info.compact } : null,
      lastFrame: this.lastFrame,
      stats: this.stats.snapshot(performance.now()),
      skipped: this.link.skipped,
      source: this.source ? { state: this.source.state, ready: this.source.ready, kind: this.sourceKind } : null,
      status: this.lastStatus,
      heatmap: this.heatmap,
      findings: this.findings ? this.findings.length : null,
      errors: this.errors.list(),
      capture: this.capture ? this.capture.snapshot() : null,
      own: this.ownFace ? this.ownFace.snapshot() : null,
      pointsShown: this.points.enabled ? this.points.points.length : 0,
      sliderHint: $('slider-hint').hidden ? null : $('slider-hint').textContent,
      slidersEnabled: this.panelEnabled,
      updateMs: this.updateMs,
      camera: this.viewer.camera.position.toArray(),
      texture: this.face && this.face.texture
        ? { width: this.face.texture.image.width, height: this.face.texture.image.height, shown: !this.viewer.heatmapOn }
        : null,
    };
  }
}

const app = new App();
window.__facecast = {
  app,
  state: () => app.snapshot(),
  positions: () => (app.face ? Array.from(app.face.live) : null),
  colors: () => (app.face ? Array.from(app.face.vertexColors) : null),
  seams: () => (app.face ? app.face.splitReport() : null),
  points: () => app.points.points.map((p) => ({ ...p, screen: app.points.screenOf(p.vertex) })),
  screenOf: (vertex) => app.points.screenOf(vertex),
  setFap: (fap, value) => app.panel.setFap(fap, value),
  neutral: () => app.panel.neutral(),
  takeControl: () => { if (!app.source) app.toggleSource(); },
  showWeights: (fp) => app.showWeights(fp),
  renderNow: () => app.viewer.renderNow(),
  bench: async (options) => (await import('./bench.js')).benchUpdate(options),
  initError: null,
};
app.init().catch((err) => {
  window.__facecast.initError = String(err && err.message ? err.message : err);
  app.reportError(`start-up failed: ${window.__facecast.initError}`);
  console.error(err);
});
