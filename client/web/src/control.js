// The puppeteer panel: a slider per low-level FAP (grouped as MPEG-4 groups them), viseme and
// expression pickers and a neutral button. It edits a FapState; the app decides where frames go.

import { FapState, sliderGroups } from './faps.js';

function el(tag, attrs = {}, children = []) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === 'text') node.textContent = v;
    else node.setAttribute(k, v);
  }
  for (const child of children) node.append(child);
  return node;
}

/**
 * What to say at the disabled sliders, in plain words, or null when the user has control.
 * @param {{controlling: boolean, sourceKind?: string|null, sourceLive?: boolean,
 *          builtin?: boolean}} state  controlling: the panel is this session's source;
 *   sourceKind: what this page sends as when it is a source ('panel', 'capture'), else null;
 *   sourceLive: the session has a source now (status.source); builtin: that source is the
 *   server's own demo
 * @returns {string|null}
 */
export function sliderHint({ controlling, sourceKind = null, sourceLive = false, builtin = false }) {
  if (controlling) return null;
  if (sourceKind === 'capture') return 'The camera moves the face now: stop it to move the sliders.';
  const take = 'Take control to move them.';
  if (!sourceLive) return `${take} Everyone watching this session then sees what the sliders do.`;
  if (builtin) {
    return `${take} Taking control pauses the demo for everyone watching; it plays again when you release control.`;
  }
  return `${take} Another source animates this session now, for everyone watching: you can take control when it stops.`;
}

export class ControlPanel {
  /**
   * @param {object} table the FAP table (fap_table.json)
   * @param {{sliders: HTMLElement, viseme: HTMLSelectElement, expression: HTMLSelectElement,
   *          intensity: HTMLInputElement, neutral: HTMLButtonElement,
   *          fullRange?: HTMLInputElement}} dom  fullRange: the "full standard range" toggle
   * @param {() => void} onChange called after every edit
   * @param {Map<number, {min: number, max: number}>|null} ranges the default slider range of
   *   each low-level FAP (faps.js loadSliderRanges); null: the standard ranges only
   */
  constructor(table, dom, onChange, ranges = null) {
    this.table = table;
    this.dom = dom;
    this.state = new FapState();
    this.onChange = onChange;
    this.ranges = ranges;
    this.fullRange = ranges === null;
    this.inputs = new Map(); // FAP number -> {input, output, fap}
    this.build();
    this.showRanges();
  }

  /** The range FAP `f`'s slider offers now: the default one, or the standard one. */
  rangeOf(f) {
    const range = this.fullRange ? null : this.ranges.get(f.number);
    return range ?? { min: f.min, max: f.max };
  }

  /**
   * Offer the full standard range on every slider (true) or the default one (false). A FAP
   * set beyond the default range comes back to its edge, and is sent so.
   */
  setFullRange(full) {
    this.fullRange = full || this.ranges === null;
    let changed = false;
    for (const { fap: f } of this.inputs.values()) {
      const { min, max } = this.rangeOf(f);
      const value = this.state.get(f.number);
      const kept = Math.min(max, Math.max(min, value));
      if (kept !== value) {
        this.state.set(f.number, kept);
        changed = true;
      }
    }
    this.showRanges();
    if (changed) this.onChange();
  }

  showRanges() {
    for (const { input, output, label, fap: f } of this.inputs.values()) {
      const { min, max } = this.rangeOf(f);
      input.min = String(min);
      input.max = String(max);
      const value = this.state.get(f.number);
      input.value = String(value);
      output.textContent = String(value);
      label.title = `FAP ${f.number}: ${f.positive_motion}, unit ${f.fapu}` +
        (f.feature_points.length ? `, feature point ${f.feature_points.join(', ')}` : '') +
        `; slider ${min}…${max} (standard ${f.min}…${f.max})`;
    }
    if (this.dom.fullRange) this.dom.fullRange.checked = this.fullRange;
  }

  build() {
    const { sliders, viseme, expression, intensity, neutral, fullRange } = this.dom;
    if (fullRange) fullRange.addEventListener('change', () => this.setFullRange(fullRange.checked));
    for (const group of sliderGroups(this.table)) {
      const body = el('div', { class: 'group-body' });
      for (const f of group.faps) {
        const id = `fap-${f.number}`;
        const input = el('input', {
          type: 'range', id, min: String(f.min), max: String(f.max), step: String(f.quant_step), value: '0',
          'data-fap': String(f.number),
        });
        const output = el('output', { for: id, text: '0' });
        const label = el('label', { for: id, text: `${f.number} ${f.name}` });
        input.addEventListener('input', () => {
          const value = Number(input.value);
          output.textContent = String(value);
          this.state.set(f.number, value);
          this.onChange();
        });
        body.append(el('div', { class: 'slider' }, [label, input, output]));
        this.inputs.set(f.number, { input, output, label, fap: f });
      }
      const details = el('details', { class: 'group', 'data-group': String(group.group) }, [
        el('summary', { text: `${group.group}. ${group.name} (${group.faps.length})` }),
        body,
      ]);
      if (group.group === 2) details.open = true;
      sliders.append(details);
    }
    for (const v of this.table.visemes) {
      viseme.append(el('option', { value: String(v.id), text: `${v.id} ${v.name} — ${v.examples}` }));
    }
    for (const x of this.table.expressions) {
      if (x.id === 0) continue; // "neutral" is the neutral button
      expression.append(el('option', { value: String(x.id), text: `${x.id} ${x.name}` }));
    }
    viseme.addEventListener('change', () => {
      this.state.setViseme(viseme.value === '' ? null : Number(viseme.value));
      this.onChange();
    });
    const setExpression = () => {
      this.state.setExpression(expression.value === '' ? null : Number(expression.value), Number(intensity.value));
      this.onChange();
    };
    expression.addEventListener('change', setExpression);
    intensity.addEventListener('input', setExpression);
    neutral.addEventListener('click', () => this.neutral());
  }

  /** Set one slider as a person would (tests use this through the page hook). */
  setFap(fap, value) {
    const entry = this.inputs.get(fap);
    if (!entry) throw new RangeError(`no slider for FAP ${fap}`);
    entry.input.value = String(value);
    entry.input.dispatchEvent(new Event('input'));
  }

  neutral() {
    this.state.neutral();
    for (const { input, output } of this.inputs.values()) {
      input.value = '0';
      output.textContent = '0';
    }
    this.dom.viseme.value = '';
    this.dom.expression.value = '';
    this.onChange();
  }

  setEnabled(enabled) {
    for (const { input } of this.inputs.values()) input.disabled = !enabled;
    this.dom.viseme.disabled = !enabled;
    this.dom.expression.disabled = !enabled;
    this.dom.intensity.disabled = !enabled;
    this.dom.neutral.disabled = !enabled;
  }
}
