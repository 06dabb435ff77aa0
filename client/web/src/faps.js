// The FAP table (generated from protocol/faps.py into fap_table.json) and the state of the
// control panel: which low-level FAPs are set, and the viseme/expression pickers.

export const NUM_FAPS = 68;
export const BLEND_MAX = 63;

/** Load the table in the browser (the JSON sits beside this module). */
export async function loadFapTable(url = new URL('./fap_table.json', import.meta.url)) {
  const response = await fetch(url);
  if (!response.ok) throw new Error(`FAP table ${url}: HTTP ${response.status}`);
  return validateFapTable(await response.json());
}

/** Check the table's shape once, so the panel can trust it. Returns the table. */
export function validateFapTable(table) {
  if (table.format !== 'facecast-fap-table/1') {
    throw new Error(`FAP table format ${table.format}, expected facecast-fap-table/1`);
  }
  if (table.faps.length !== NUM_FAPS) throw new Error(`FAP table has ${table.faps.length} FAPs`);
  table.faps.forEach((f, i) => {
    if (f.number !== i + 1) throw new Error(`FAP table entry ${i} is FAP ${f.number}`);
    if (!(f.min <= 0 && f.max > 0)) throw new Error(`FAP ${f.number} range ${f.min}..${f.max}`);
  });
  return table;
}

/** Load the default slider ranges (slider_ranges.json, beside this module). */
export async function loadSliderRanges(table, url = new URL('./slider_ranges.json', import.meta.url)) {
  const response = await fetch(url);
  if (!response.ok) throw new Error(`slider ranges ${url}: HTTP ${response.status}`);
  return validateSliderRanges(await response.json(), table);
}

/**
 * The default range of every low-level FAP's slider, checked against the standard range of
 * the FAP table: a Map FAP number -> {min, max}, FAP units, with min <= 0 < max.
 */
export function validateSliderRanges(ranges, table) {
  if (ranges.format !== 'facecast-slider-ranges/1') {
    throw new Error(`slider ranges format ${ranges.format}, expected facecast-slider-ranges/1`);
  }
  const out = new Map();
  for (const f of table.faps) {
    if (f.number < 3) continue;
    const range = ranges.ranges[String(f.number)];
    if (!range) throw new Error(`slider ranges: FAP ${f.number} has none`);
    const [min, max] = range;
    if (!(f.min <= min && min <= 0 && 0 < max && max <= f.max)) {
      throw new Error(`slider range of FAP ${f.number} ${min}..${max} is not within ${f.min}..${f.max}`);
    }
    out.set(f.number, { min, max });
  }
  return out;
}

/** Low-level groups (2..10) with their FAP records, in table order, for the sliders. */
export function sliderGroups(table) {
  return table.groups
    .filter((g) => g.group >= 2)
    .map((g) => ({ group: g.group, name: g.name, faps: g.faps.map((n) => table.faps[n - 1]) }));
}

/**
 * What the panel sends: low-level FAP values plus optional viseme / expression field sets.
 * Only non-zero FAPs go on the wire, but a FAP set back to 0 must be sent as 0 once so that a
 * server that holds values between frames returns it to neutral; `pendingZero` tracks those.
 */
export class FapState {
  constructor() {
    this.values = new Map(); // FAP number -> value (non-zero only)
    this.pendingZero = new Set();
    this.viseme = null; // [select1, select2, blend, define]
    this.expression = null; // [select1, intensity1, select2, intensity2, init_face, define]
    this.number = 0;
  }

  set(fap, value) {
    if (!Number.isInteger(fap) || fap < 3 || fap > NUM_FAPS) {
      throw new RangeError(`FAP ${fap} is not a low-level FAP (3..68)`);
    }
    if (!Number.isFinite(value)) throw new RangeError(`FAP ${fap} value ${value} is not finite`);
    if (value === 0) {
      if (this.values.delete(fap)) this.pendingZero.add(fap);
    } else {
      this.values.set(fap, value);
      this.pendingZero.delete(fap);
    }
  }

  get(fap) {
    return this.values.get(fap) ?? 0;
  }

  /** Viseme `id` (0..14) at full blend, or null for none. */
  setViseme(id, blend = BLEND_MAX) {
    this.viseme = id === null ? null : [id, 0, blend, 0];
  }

  /** Expression `id` (0..6) at `intensity` (0..63), or null for none. */
  setExpression(id, intensity = BLEND_MAX) {
    this.expression = id === null ? null : [id, intensity, 0, 0, 0, 0];
  }

  /** Everything back to the neutral face. */
  neutral() {
    for (const fap of this.values.keys()) this.pendingZero.add(fap);
    this.values.clear();
    this.viseme = null;
    this.expression = null;
  }

  /**
   * The fields of the next "fap" message: {n, t, f, vis?, exp?}. `f` is a Map so that msgpack
   * writes integer keys (the server rejects "3" for 3).
   * @param {number} t source time in seconds
   */
  nextFrame(t) {
    const f = new Map();
    for (const fap of this.pendingZero) f.set(fap, 0);
    this.pendingZero.clear();
    for (const [fap, value] of this.values) f.set(fap, value);
    const frame = { n: this.number, t, f };
    this.number += 1;
    if (this.viseme) frame.vis = this.viseme.slice();
    if (this.expression) frame.exp = this.expression.slice();
    return frame;
  }
}
