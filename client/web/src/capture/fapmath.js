// MediaPipe landmarks → MPEG-4 FAPs, with the Python tracker's math (client/tracking/):
//
//  1. landmarks (normalised x, y to the image, z in x's scale) → pixels (x·w, y·h, z·w) → face
//     axes of a camera view: (x, −y, −z)                                      (sources.py)
//  2. per frame, the similarity pose (s, R, t) of the rigid head landmarks relative to the
//     neutral frame (Kabsch–Umeyama; kabsch.js)                               (headmotion.py)
//  3. compensation p̃ = R0 · Rᵀ (p − t) / s, R0 the face axes of the neutral frame
//  4. FAP_k = sign_k · (p̃ − p̃₀)[axis_k] / (FAPU0_k / 1024); unidirectional FAPs ≥ 0; no FAPs
//     along z (a monocular tracker's depth is a guess); untracked inner-lip FAPs copy their
//     outer-lip twins                                                  (faps_from_points.py)
//  5. head FAPs 48–50 in AU from R0 R R0ᵀ = Ry(yaw) Rx(pitch) Rz(roll)
//  6. eyeball FAPs 23–26 in AU from the refined iris landmarks (478-point frames): the iris's
//     (x, y) shift against the eye corners' midpoint, relative to the neutral frame, in
//     eyeball radii (0.35 × the corner-to-corner width) is the gaze's (x, y); gaze =
//     Ry(yaw) Rx(pitch) ẑ; a closed eye (lid gap < 0.4 × neutral) holds its gaze
//                                                                  (faps_from_points.py)
//
// R0's up is the image's up, as the Python reader gives it (sources.py, `Track.up`): camera
// landmarks of an upright face. Inferring it from the face (eyes minus mouth) would lean with
// the face's profile and tilt every axis by about a degree on a real clip.
//
// With a capture model (capture_model.json: the model fit of docs/TRACKING.md §10, modelfit.js)
// the head pose is fitted on the stable landmarks, R0 is the canonical face's axes, and the
// translational FAPs are those whose deformation under the server's semantics best matches all
// 468 landmarks (client/tracking/model_pipeline.py); eyeball and head FAPs are read as above.
//
// The node test replays tests/vectors/tracking/*.json (written by the Python tracker) through
// this module and compares the FAPs.

import { fitKabsch, undoPose } from './kabsch.js';
import { ModelFit } from './modelfit.js';

const AU_RADIANS = 1e-5;
const HEAD_FAPS = [48, 49, 50];
/** The image's up in face-axes pixels (toFaceAxes flips y): the Python reader's `Track.up`. */
export const IMAGE_UP = [0, 1, 0];
// Eyeball FAPs (faps_from_points.EYES, EYE_RADIUS_PER_WIDTH, EYE_CLOSED_FRACTION).
const EYES = [
  { yaw: 23, pitch: 25, pupil: '3.5', corners: ['3.7', '3.11'], lids: ['3.1', '3.3'] },
  { yaw: 24, pitch: 26, pupil: '3.6', corners: ['3.12', '3.8'], lids: ['3.2', '3.4'] },
];
const EYE_RADIUS_PER_WIDTH = 0.35;
const EYE_CLOSED_FRACTION = 0.4;
const isIris = (i) => i >= 468 && i < 478;
const INNER_FROM_OUTER = new Map([[4, 51], [5, 52], [6, 53], [7, 54], [8, 55], [9, 56], [10, 57], [11, 58], [12, 59], [13, 60]]);

function fpKey(label) {
  const [g, i] = label.split('.').map(Number);
  return g * 1000 + i;
}

const sub = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
const norm = (a) => Math.sqrt(dot(a, a));
const scale = (a, k) => [a[0] * k, a[1] * k, a[2] * k];
const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
const finite3 = (p) => p !== null && Number.isFinite(p[0]) && Number.isFinite(p[1]) && Number.isFinite(p[2]);
/** R (row-major 3×3 as nested rows) times p. */
const mulRows = (rows, p) => [dot(rows[0], p), dot(rows[1], p), dot(rows[2], p)];

/** A landmark (MediaPipe {x, y, z} or [x, y, z]) in face-axes pixels. */
export function toFaceAxes(landmark, width, height) {
  const [x, y, z] = Array.isArray(landmark) ? landmark : [landmark.x, landmark.y, landmark.z];
  return [x * width, -(y * height), -(z * width)];
}

/**
 * R0 (rows: the face's +x left, +y up, +z out, in capture axes) from neutral FP positions.
 * @param {Map<string, number[]>} neutral FP label → point
 * @param {Map<string, {side: number, mirror: string}>} info
 * @param {number[] | null} up a capture direction known to be up (camera: IMAGE_UP), or null
 *   to infer it as eye/brow minus mouth/chin points (faps_from_points.face_axes)
 */
export function faceAxes(neutral, info, up = null) {
  let lr = [0, 0, 0];
  let pairs = 0;
  const upper = [];
  const lower = [];
  for (const [label, p] of neutral) {
    if (!finite3(p)) continue;
    const { side, mirror } = info.get(label);
    if (side > 0) {
      const q = neutral.get(mirror);
      if (q !== undefined && finite3(q)) {
        lr = [lr[0] + p[0] - q[0], lr[1] + p[1] - q[1], lr[2] + p[2] - q[2]];
        pairs += 1;
      }
    }
    const group = Number(label.split('.')[0]);
    if (group === 3 || group === 4 || group === 11) upper.push(p);
    else if (group === 2 || group === 8) lower.push(p);
  }
  if (pairs === 0 || norm(lr) === 0) throw new Error('no mirrored feature-point pair on the neutral face');
  const mean = (pts) => scale(pts.reduce((a, p) => [a[0] + p[0], a[1] + p[1], a[2] + p[2]], [0, 0, 0]), 1 / pts.length);
  const x = scale(lr, 1 / norm(lr));
  if (up === null) {
    if (!upper.length || !lower.length) throw new Error('the neutral face lacks eye/brow or mouth points');
    up = sub(mean(upper), mean(lower));
  }
  let y = sub(up, scale(x, dot(up, x)));
  if (!(norm(y) > 1e-6 * norm(up))) throw new Error('the up direction is parallel to the face\'s left-right axis');
  y = scale(y, 1 / norm(y));
  return [x, y, cross(x, y)];
}

/** FAPU0 per unit name from neutral FP positions in face axes (faps_from_points.measure_fapu). */
export function measureFapu(neutral) {
  const get = (label) => {
    const p = neutral.get(label);
    return p !== undefined && finite3(p) ? p : null;
  };
  const out = {};
  const lids = [];
  for (const [top, bottom] of [['3.1', '3.3'], ['3.2', '3.4']]) {
    const a = get(top), b = get(bottom);
    if (a && b) lids.push(a[1] - b[1]);
  }
  if (lids.length) out.IRISD = lids.reduce((s, v) => s + v, 0) / lids.length;
  const eye = (pupil, [c1, c2]) => {
    const p = get(pupil);
    if (p) return p;
    const a = get(c1), b = get(c2);
    return a && b ? scale([a[0] + b[0], a[1] + b[1], a[2] + b[2]], 0.5) : null;
  };
  const left = eye('3.5', ['3.7', '3.11']);
  const right = eye('3.6', ['3.8', '3.12']);
  if (left && right) out.ES = left[0] - right[0];
  const nose = get('9.15');
  const eyes = [left, right].filter((e) => e !== null);
  if (nose && eyes.length) out.ENS = eyes.reduce((s, e) => s + e[1], 0) / eyes.length - nose[1];
  let lip = get('2.2');
  if (!lip) {
    const a = get('8.1'), b = get('8.2');
    if (a && b) lip = scale([a[0] + b[0], a[1] + b[1], a[2] + b[2]], 0.5);
  }
  if (nose && lip) out.MNS = nose[1] - lip[1];
  let lc = get('8.3'), rc = get('8.4');
  if (!lc || !rc) { lc = get('2.4'); rc = get('2.5'); }
  if (lc && rc) out.MW = lc[0] - rc[0];
  for (const unit of Object.keys(out)) if (!(out[unit] > 0)) delete out[unit];
  return out;
}

/** (pitch, yaw, roll) FAPs 48–50 in AU from a face-axes rotation (rows). */
export function headFaps(rows, table) {
  const pitch = Math.asin(Math.max(-1, Math.min(1, -rows[1][2])));
  const yaw = Math.atan2(rows[0][2], rows[2][2]);
  const roll = Math.atan2(rows[1][0], rows[1][1]);
  const [sp, sy, sr] = HEAD_FAPS.map((n) => table.faps[n - 1].sign);
  return new Map([[48, (sp * pitch) / AU_RADIANS], [49, (sy * yaw) / AU_RADIANS], [50, (sr * roll) / AU_RADIANS]]);
}

/**
 * (yaw, pitch) FAPs 23/24 and 25/26 in AU from an iris shift (x, y) in eyeball radii
 * (faps_from_points.gaze_from_offset): the gaze is (x, y, √(1 − x² − y²)) = Ry(yaw) Rx(pitch) ẑ.
 */
export function gazeFaps(x, y, eye, table) {
  const r = Math.hypot(x, y);
  if (r > 1) { x /= r; y /= r; }
  const z = Math.sqrt(Math.max(0, 1 - x * x - y * y));
  const yaw = Math.atan2(x, z);
  const pitch = Math.asin(Math.max(-1, Math.min(1, -y)));
  return [
    (table.faps[eye.yaw - 1].sign * yaw) / AU_RADIANS,
    (table.faps[eye.pitch - 1].sign * pitch) / AU_RADIANS,
  ];
}

/**
 * Live landmark frames → FAP frames, relative to a neutral frame the user chose.
 */
export class FapTracker {
  /**
   * @param {object} table fap_table.json
   * @param {object} map capture/mediapipe_map.json
   * @param {{useDepth?: boolean, up?: number[] | null, model?: object | null,
   *          semantics?: string}} options `up`: see faceAxes; `model`: capture_model.json for
   *   the model fit under `semantics` ('calibrated' or 'standard'), else the one-axis readout
   */
  constructor(table, map, { useDepth = false, up = IMAGE_UP, model = null, semantics = 'calibrated' } = {}) {
    this.table = table;
    this.points = map.points.slice().sort((a, b) => fpKey(a.fp) - fpKey(b.fp));
    this.info = new Map(this.points.map((p) => [p.fp, { side: p.side, mirror: p.mirror }]));
    this.fit = model ? new ModelFit(model, table, semantics) : null;
    this.headIndices = this.fit ? this.fit.stable : map.head;
    this.useDepth = useDepth;
    this.up = up;
    // Only iris landmarks follow the eyeball (sources.py, `Track.gaze`).
    const pupils = this.points.filter((p) => EYES.some((e) => e.pupil === p.fp));
    this.gaze = pupils.length > 0 && pupils.every((p) => p.landmarks.every(isIris));
    this.neutral = null;
  }

  /** FP label → face-axes point, and the head points, of one landmark frame. */
  gather(landmarks, width, height) {
    const n = landmarks.length;
    const fps = new Map();
    for (const { fp, landmarks: idx } of this.points) {
      if (Math.max(...idx) >= n) continue;
      const sum = [0, 0, 0];
      for (const i of idx) {
        const p = toFaceAxes(landmarks[i], width, height);
        sum[0] += p[0]; sum[1] += p[1]; sum[2] += p[2];
      }
      fps.set(fp, scale(sum, 1 / idx.length));
    }
    const head = this.headIndices.filter((i) => i < n).map((i) => toFaceAxes(landmarks[i], width, height));
    return { fps, head };
  }

  /** The model's V landmarks in face-axes pixels. */
  modelPoints(landmarks, width, height) {
    return landmarks.slice(0, this.fit.V).map((p) => toFaceAxes(p, width, height));
  }

  /** Take this frame as the neutral face: R0, FAPU0 and the FAP plan. Returns the FAPU0. */
  setNeutral(landmarks, width, height) {
    const { fps, head } = this.gather(landmarks, width, height);
    const all = this.fit ? this.modelPoints(landmarks, width, height) : null;
    const r0 = all ? this.fit.faceAxes(all) : faceAxes(fps, this.info, this.up);
    const face = new Map([...fps].map(([fp, p]) => [fp, mulRows(r0, p)]));
    const fapu0 = measureFapu(face);
    const plan = [];
    if (this.fit) this.fit.prepare(fapu0);
    for (const f of this.fit ? [] : this.table.faps) {
      if (f.motion !== 'translation' || f.feature_points.length === 0) continue;
      const fp = f.feature_points[0];
      if (!face.has(fp)) continue;
      if (f.axis === 2 && !this.useDepth) continue;
      const unit = fapu0[f.fapu];
      if (!(unit > 0)) continue;
      plan.push({ number: f.number, fp, axis: f.axis, coef: (f.sign * 1024) / unit });
    }
    const measured = new Set(plan.map((p) => p.number));
    const derived = this.fit ? [] : [...INNER_FROM_OUTER].filter(([inner, outer]) => !measured.has(inner) && measured.has(outer));
    const unidirectional = this.table.faps.filter((f) => f.unidirectional).map((f) => f.number);
    const eyes = [];
    for (const eye of this.gaze ? EYES : []) {
      const [pupil, a, b] = [eye.pupil, ...eye.corners].map((fp) => face.get(fp));
      if (pupil === undefined || a === undefined || b === undefined) continue;
      const width = Math.hypot(a[0] - b[0], a[1] - b[1]);
      if (!(width > 0)) continue;
      const [top, bottom] = eye.lids.map((fp) => face.get(fp));
      const gap0 = top !== undefined && bottom !== undefined ? top[1] - bottom[1] : NaN;
      eyes.push({
        ...eye,
        offset0: [pupil[0] - (a[0] + b[0]) / 2, pupil[1] - (a[1] + b[1]) / 2],
        radius: EYE_RADIUS_PER_WIDTH * width,
        gap0: gap0 > 0 ? gap0 : null,
      });
    }
    // The gaze a closed eye holds (the Python pipeline holds a FAP it cannot measure).
    const lastGaze = new Map(eyes.flatMap((e) => [[e.yaw, 0], [e.pitch, 0]]));
    const base = all ? all.map((p) => mulRows(r0, p)) : null;
    this.neutral = { head, face, r0, fapu0, plan, derived, unidirectional, eyes, lastGaze, base };
    return fapu0;
  }

  /** The FAP numbers every frame carries (measured, derived, gaze, head). */
  get produced() {
    if (!this.neutral) return [];
    const { plan, derived, eyes } = this.neutral;
    return [
      ...(this.fit ? this.fit.faps : plan.map((p) => p.number)),
      ...derived.map(([inner]) => inner),
      ...eyes.flatMap((e) => [e.yaw, e.pitch]),
      ...HEAD_FAPS,
    ].sort((a, b) => a - b);
  }

  /**
   * FAPs of one frame.
   * @returns {Map<number, number>} FAP number → value (FAP units, unrounded)
   * @throws {Error} when the head landmarks cannot fix a pose
   */
  faps(landmarks, width, height) {
    if (!this.neutral) throw new Error('no neutral frame yet');
    const { head: headNeutral, face: neutralFace, r0, plan, derived, unidirectional, eyes, lastGaze } = this.neutral;
    const { fps, head } = this.gather(landmarks, width, height);
    const pose = fitKabsch(headNeutral, head, true);
    const values = new Map();
    const comp = new Map();
    const compensated = (fp) => {
      let p = comp.get(fp);
      if (p === undefined) {
        p = mulRows(r0, undoPose(pose, fps.get(fp)));
        comp.set(fp, p);
      }
      return p;
    };
    for (const { number, fp, axis, coef } of plan) {
      values.set(number, coef * (compensated(fp)[axis] - neutralFace.get(fp)[axis]));
    }
    for (const [inner, outer] of derived) values.set(inner, values.get(outer));
    for (const n of unidirectional) if (values.has(n)) values.set(n, Math.max(0, values.get(n)));
    if (this.fit) {
      const { base } = this.neutral;
      const delta = new Float64Array(3 * this.fit.V);
      this.modelPoints(landmarks, width, height).forEach((p, v) => {
        const q = mulRows(r0, undoPose(pose, p));
        for (let a = 0; a < 3; a++) delta[3 * v + a] = q[a] - base[v][a];
      });
      for (const [n, v] of this.fit.solve(delta)) values.set(n, v);
    }
    for (const eye of eyes) {
      // A closed eye's iris is the tracker's guess under the lid: its last gaze is held.
      const gap = eye.gap0 === null ? NaN : compensated(eye.lids[0])[1] - compensated(eye.lids[1])[1];
      if (!(gap < EYE_CLOSED_FRACTION * eye.gap0)) {
        const [p, a, b] = [eye.pupil, ...eye.corners].map(compensated);
        const x = (p[0] - (a[0] + b[0]) / 2 - eye.offset0[0]) / eye.radius;
        const y = (p[1] - (a[1] + b[1]) / 2 - eye.offset0[1]) / eye.radius;
        const [yaw, pitch] = gazeFaps(x, y, eye, this.table);
        lastGaze.set(eye.yaw, yaw);
        lastGaze.set(eye.pitch, pitch);
      }
      values.set(eye.yaw, lastGaze.get(eye.yaw));
      values.set(eye.pitch, lastGaze.get(eye.pitch));
    }
    // R0 · R · R0ᵀ: the head rotation expressed in face axes
    const R = pose.R;
    const rRows = [[R[0], R[1], R[2]], [R[3], R[4], R[5]], [R[6], R[7], R[8]]];
    const r0R = r0.map((row) => [0, 1, 2].map((c) => row[0] * rRows[0][c] + row[1] * rRows[1][c] + row[2] * rRows[2][c]));
    const faceRot = r0R.map((row) => r0.map((r0row) => dot(row, r0row)));
    for (const [n, v] of headFaps(faceRot, this.table)) values.set(n, v);
    return values;
  }
}
