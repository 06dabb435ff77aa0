// "Your face": drop a head on the page, and it is uploaded (admin token), tagged by the server
// when it comes without an FDP, and shown with its feature points; drag a wrong point over the
// surface, see its heat-map under the draft, save the FDP, and the face is rebuilt with it.

import { api } from './api.js';
import { faceIdFor, progressText, sortFiles } from './upload.js';

const POLL_MS = 200;

function sleep(ms) {
  return new Promise((resolve) => setTimeout(resolve, ms));
}

export class OwnFace {
  /**
   * @param {object} app the page: its point editor, face list, heat-map and watch()
   * @param {{drop: HTMLElement, stage: HTMLElement, files: HTMLInputElement, edit: HTMLInputElement,
   *          status: HTMLElement, editStatus: HTMLElement, save: HTMLButtonElement,
   *          discard: HTMLButtonElement}} dom
   */
  constructor(app, dom) {
    this.app = app;
    this.dom = dom;
    this.meshId = null;
    this.editable = false;
    this.draft = null; // the FDP document being edited (from GET /fdp), or null
    this.previewSeq = 0;
    this.upload = { id: null, state: 'idle', text: '' };
    this.preview = null; // {label, nonZero, peakVertex}
    this.saving = { state: 'idle', revision: null, text: '' };
    for (const target of [dom.drop, dom.stage]) {
      target.addEventListener('dragover', (e) => {
        e.preventDefault();
        dom.drop.classList.add('over');
      });
      target.addEventListener('dragleave', () => dom.drop.classList.remove('over'));
      target.addEventListener('drop', (e) => {
        e.preventDefault();
        dom.drop.classList.remove('over');
        this.uploadFiles([...e.dataTransfer.files]);
      });
    }
    dom.files.addEventListener('change', () => this.uploadFiles([...dom.files.files]));
    dom.edit.addEventListener('change', () => app.points.setEnabled(dom.edit.checked));
    dom.save.addEventListener('click', () => this.save());
    dom.discard.addEventListener('click', () => this.discard());
  }

  report(text, which = 'status') {
    this.dom[which].textContent = text;
  }

  /** Upload dropped files as one head; when it is ready, watch it with its points shown. */
  async uploadFiles(files) {
    try {
      const { mesh, fdp, materials } = sortFiles(files);
      const taken = new Set([...document.querySelectorAll('#mesh option')].map((o) => o.value));
      const id = faceIdFor(mesh.name, taken);
      const form = new FormData();
      form.append('mesh', mesh, mesh.name);
      if (fdp) form.append('fdp', fdp, fdp.name);
      for (const m of materials) form.append('material', m, m.name);
      form.append('id', id);
      this.upload = { id, state: 'uploading', text: `uploading ${files.length} files` };
      this.report(`${id}: ${this.upload.text}${fdp ? '' : ' (no FDP: the server tags it)'}`);
      await api.upload(form);
      const show = (text, state) => {
        this.upload = { id, state, text };
        this.report(`${id}: ${text}`);
      };
      const details = await this.follow(id, (d) => ({ state: d.state, progress: d.weights, error: d.error }), show);
      if (details.state !== 'ready') return;
      await this.app.showUploaded(id);
      this.dom.edit.checked = true;
      this.app.points.setEnabled(true);
    } catch (err) {
      this.upload = { ...this.upload, state: 'failed', text: err.message };
      this.report(`upload: ${err.message}`);
    } finally {
      this.dom.files.value = '';
    }
  }

  /**
   * Poll a face's details until `done(details)` (default: no longer loading), passing the words
   * for `pick(details)`'s progress to `show(text, state)`.
   */
  async follow(id, pick, show, done = (d) => pick(d).state !== 'loading') {
    for (;;) {
      const details = await api.mesh(id);
      const { state, progress, error } = pick(details);
      show(progressText(state, progress, error), state);
      if (done(details)) return { ...details, state };
      await sleep(POLL_MS);
    }
  }

  /** A face is on screen (the page loaded it): show its points; uploads can be edited. */
  faceShown(id, meta) {
    this.meshId = id;
    this.editable = meta.origin === 'upload';
    this.draft = null;
    this.preview = null;
    this.app.points.setPoints(meta.feature_points ?? []);
    const low = (meta.feature_points ?? []).filter((p) => p.confidence !== null && p.confidence < 0.5);
    this.report(
      this.editable
        ? `${meta.feature_points?.length ?? 0} points${low.length ? `, ${low.length} to review (red): ${low.map((p) => p.label).join(' ')}` : ''}; drag one to fix it`
        : 'only an uploaded face\'s points can be saved here',
      'editStatus',
    );
    this.dom.save.disabled = true;
    this.dom.discard.disabled = true;
  }

  /** A point was dropped on `vertex`: put it in the draft and show its heat-map under it. */
  async moved(label, vertex) {
    if (!this.editable) {
      this.report('this face was not uploaded here: its FDP cannot be saved', 'editStatus');
      return;
    }
    const seq = ++this.previewSeq;
    const id = this.meshId;
    try {
      this.draft ??= await api.fdp(id);
      this.draft.points[label] = { vertex }; // placed by hand: no confidence
      this.dom.save.disabled = false;
      this.dom.discard.disabled = false;
      this.report(`${label} on vertex ${vertex}: computing its heat-map…`, 'editStatus');
      const weights = await api.previewWeights(id, label, this.draft);
      if (seq !== this.previewSeq || id !== this.meshId) return; // a later drag supersedes it
      const { nonZero } = this.app.paintWeights(label, weights, true);
      let peakVertex = 0;
      for (let i = 1; i < weights.length; i += 1) if (weights[i] > weights[peakVertex]) peakVertex = i;
      this.preview = { label, nonZero, peakVertex };
      this.report(`${label} on vertex ${vertex}: ${nonZero} vertices influenced (draft; Save FDP to keep it)`, 'editStatus');
    } catch (err) {
      if (seq === this.previewSeq) this.report(err.message, 'editStatus');
    }
  }

  /** PUT the draft; once the server has rebuilt the face, watch it again. */
  async save() {
    if (!this.draft) return;
    const id = this.meshId;
    this.dom.save.disabled = true;
    try {
      const { revision } = await api.saveFdp(id, this.draft);
      this.saving = { state: 'loading', revision, text: 'saved; rebuilding the face' };
      const pick = (d) => ({ state: d.fdp_update?.state ?? 'loading', progress: d.fdp_update ?? {}, error: d.fdp_update?.error });
      const show = (text, state) => {
        this.saving = { state, revision, text };
        this.report(`rebuilding ${id}: ${text}`, 'editStatus');
      };
      const done = (d) => d.fdp_revision >= revision || d.fdp_update?.state === 'failed';
      const details = await this.follow(id, pick, show, done);
      if (details.fdp_update?.state === 'failed') throw new Error(details.fdp_update.error);
      this.saving = { state: 'ready', revision, text: `FDP revision ${revision} in use` };
      await this.app.reloadFace();
      this.report(`saved: FDP revision ${revision}; animate it with the sliders, a .fap replay or the camera`, 'editStatus');
    } catch (err) {
      this.saving = { state: 'failed', revision: null, text: err.message };
      this.dom.save.disabled = false;
      this.report(err.message, 'editStatus');
    }
  }

  /** Forget the draft: the points go back to the saved FDP. */
  async discard() {
    this.draft = null;
    this.previewSeq += 1;
    await this.app.reloadFace();
  }

  snapshot() {
    return {
      upload: { ...this.upload },
      editable: this.editable,
      edits: this.app.points.edits(),
      draft: this.draft !== null,
      preview: this.preview,
      saving: { ...this.saving },
    };
  }
}
