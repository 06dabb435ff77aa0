// The model fit of the Python tracker (client/tracking/model_tracking.py, solver.py,
// landmark_model.py; docs/TRACKING.md §10) for the in-page capture:
//
//  * the model: the server's deformation of the demo face at its 468 vertices (= MediaPipe's
//    landmarks), Δ = W · rows(semantics, FAPU) · f, from capture_model.json (W in ELL form, the
//    demo FDP's feature points and links, and the standard and calibrated semantics);
//  * the face axes: R0, the rotation of the similarity taking the neutral frame's stable
//    landmarks onto the canonical face's;
//  * the FAPs: bounded least squares |B f − Δ|² + ρ Σ G_nn f_n², lo ≤ f ≤ hi, started from the
//    clipped unbounded solution, then a fixed number of projected coordinate-descent sweeps
//    (the same arithmetic as FapSolver, so golden vectors compare the two).
//
// tests/vectors/tracking/mediapipe_single_face_model.json (written by the Python tracker) keeps
// the two equal: client/web/test/capture.test.js.

import { fitKabsch } from './kabsch.js';

export const RIDGE = 1e-3; // solver.RIDGE
export const SWEEPS = 40; // solver.SWEEPS
const MIN_COLUMN = 1e-12; // solver.MIN_COLUMN
const NUM_FAPS = 68;

/** (K, 3, 68) coefficient rows of a semantics JSON object over `points` (null: not listed). */
function semanticsRows(sem, points) {
  return points.map((fp) => {
    const entries = sem.points[fp];
    if (entries === undefined) return null;
    const row = [new Float64Array(NUM_FAPS), new Float64Array(NUM_FAPS), new Float64Array(NUM_FAPS)];
    for (const [n, v] of Object.entries(entries)) for (let a = 0; a < 3; a++) row[a][Number(n) - 1] = v[a];
    return row;
  });
}

/** Cholesky solve of a symmetric positive definite n×n system (rows of Float64Array). */
function choleskySolve(g, h) {
  const n = h.length;
  const L = g.map(() => new Float64Array(n));
  for (let i = 0; i < n; i++) {
    for (let j = 0; j <= i; j++) {
      let s = g[i][j];
      for (let k = 0; k < j; k++) s -= L[i][k] * L[j][k];
      L[i][j] = i === j ? Math.sqrt(s) : s / L[j][j];
    }
  }
  const y = new Float64Array(n);
  for (let i = 0; i < n; i++) {
    let s = h[i];
    for (let k = 0; k < i; k++) s -= L[i][k] * y[k];
    y[i] = s / L[i][i];
  }
  const x = new Float64Array(n);
  for (let i = n - 1; i >= 0; i--) {
    let s = y[i];
    for (let k = i + 1; k < n; k++) s -= L[k][i] * x[k];
    x[i] = s / L[i][i];
  }
  return x;
}

export class ModelFit {
  /**
   * @param {object} model capture/capture_model.json
   * @param {object} table fap_table.json
   * @param {string} semantics 'calibrated' or 'standard' (a key of model.semantics)
   */
  constructor(model, table, semantics = 'calibrated') {
    const sem = model.semantics[semantics];
    if (sem === undefined) throw new Error(`no FAP semantics ${JSON.stringify(semantics)} in the capture model`);
    this.table = table;
    this.semantics = sem;
    this.points = model.feature_points;
    this.stable = model.stable;
    this.canonicalStable = model.stable.map((i) => model.neutral[i]);
    this.V = model.vertices;
    const K = this.points.length;
    this.W = Array.from({ length: this.V }, () => new Float64Array(K));
    model.ell_indices.forEach((row, v) => row.forEach((k, j) => { this.W[v][k] += model.ell_weights[v][j]; }));
    this.links = model.links;
    this.listed = semanticsRows(sem, this.points);
    this.standard = semanticsRows(model.semantics.standard, this.points);
  }

  /** R0 (rows) from the neutral frame's landmarks in face-axes pixels. */
  faceAxes(landmarks) {
    const pose = fitKabsch(this.stable.map((i) => landmarks[i]), this.canonicalStable, true);
    const R = pose.R;
    return [[R[0], R[1], R[2]], [R[3], R[4], R[5]], [R[6], R[7], R[8]]];
  }

  /** (K, 3, 68) feature-point displacement per FAP unit on a face of FAPU0 `fapu0` (as
   *  protocol.semantics.fap_rows folds it: listed rows, else standard, then the links). */
  rows(fapu0) {
    const unit = this.table.faps.map((f) => (fapu0[f.fapu] > 0 ? fapu0[f.fapu] / 1024 : 0));
    const own = this.points.map((_, k) => {
      const row = this.listed[k] ?? this.standard[k];
      return [0, 1, 2].map((a) => Float64Array.from({ length: NUM_FAPS }, (_, n) => (row ? row[a][n] * unit[n] : 0)));
    });
    const out = own.map((row) => row.map((axis) => Float64Array.from(axis)));
    const pos = new Map(this.points.map((fp, k) => [fp, k]));
    for (const [follower, { leader, factor }] of Object.entries(this.links)) {
      const f = pos.get(follower);
      const l = pos.get(leader);
      if (f === undefined || l === undefined) continue;
      if (this.semantics.complete_rows && this.listed[f] !== null) continue;
      for (let a = 0; a < 3; a++) for (let n = 0; n < NUM_FAPS; n++) out[f][a][n] += factor[a] * own[l][a][n];
    }
    return out;
  }

  /** Build the solver for this performer's FAPU0 (capture units). */
  prepare(fapu0) {
    const rows = this.rows(fapu0);
    const M = this.V * 3;
    const full = Array.from({ length: NUM_FAPS }, () => new Float64Array(M));
    for (let v = 0; v < this.V; v++) {
      const w = this.W[v];
      for (let k = 0; k < w.length; k++) {
        if (w[k] === 0) continue;
        for (let a = 0; a < 3; a++) {
          const r = rows[k][a];
          for (let n = 0; n < NUM_FAPS; n++) if (r[n] !== 0) full[n][3 * v + a] += w[k] * r[n];
        }
      }
    }
    const energy = full.map((col) => col.reduce((s, x) => s + x * x, 0));
    const top = Math.max(0, ...energy);
    this.columns = energy.flatMap((e, n) => (top > 0 && e > MIN_COLUMN * top ? [n] : []));
    this.faps = this.columns.map((n) => n + 1);
    this.basis = this.columns.map((n) => full[n]);
    const c = this.columns.length;
    this.gram = this.basis.map((bi, i) => Float64Array.from({ length: c }, (_, j) => {
      let s = 0;
      const bj = this.basis[j];
      for (let m = 0; m < M; m++) s += bi[m] * bj[m];
      return i === j ? s * (1 + RIDGE) : s;
    }));
    this.lo = this.columns.map((n) => (this.table.faps[n].unidirectional ? 0 : this.table.faps[n].min));
    this.hi = this.columns.map((n) => this.table.faps[n].max);
  }

  /** FAP number → value for the (V·3) displacements `delta` (face axes, capture units). */
  solve(delta) {
    const c = this.columns.length;
    const h = this.basis.map((b) => b.reduce((s, x, m) => s + x * delta[m], 0));
    const start = choleskySolve(this.gram, h);
    const f = Float64Array.from(start, (x, j) => Math.min(this.hi[j], Math.max(this.lo[j], x)));
    for (let sweep = 0; sweep < SWEEPS; sweep++) {
      for (let j = 0; j < c; j++) {
        let s = 0;
        for (let i = 0; i < c; i++) s += f[i] * this.gram[i][j];
        const step = (s - h[j]) / this.gram[j][j];
        f[j] = Math.min(this.hi[j], Math.max(this.lo[j], f[j] - step));
      }
    }
    return new Map(this.faps.map((n, j) => [n, f[j]]));
  }
}
