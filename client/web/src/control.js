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

export class ControlPanel {
  /**
   * @param {object} table the FAP table (fap_table.json)
   * @param {{sliders: HTMLElement, viseme: HTMLSelectElement, expression: HTMLSelectElement,
   *          intensity: HTMLInputElement, neutral: HTMLButtonElement}} dom
   * @param {() => void} onChange called after every edit
   */
  constructor(table, dom, onChange) {
    this.table = table;
    this.dom = dom;
    this.state = new FapState();
    this.onChange = onChange;
    this.inputs = new Map(); // FAP number -> {input, output}
    this.build();
  }

  build() {
    const { sliders, viseme, expression, intensity, neutral } = this.dom;
    for (const group of sliderGroups(this.table)) {
      const body = el('div', { class: 'group-body' });
      for (const f of group.faps) {
        const id = `fap-${f.number}`;
        const input = el('input', {
          type: 'range', id, min: String(f.min), max: String(f.max), step: String(f.quant_step), value: '0',
          'data-fap': String(f.number),
        });
        const output = el('output', { for: id, text: '0' });
        const label = el('label', {
          for: id,
          title: `FAP ${f.number}: ${f.positive_motion}, unit ${f.fapu}` +
            (f.feature_points.length ? `, feature point ${f.feature_points.join(', ')}` : ''),
          text: `${f.number} ${f.name}`,
        });
        input.addEventListener('input', () => {
          const value = Number(input.value);
          output.textContent = String(value);
          this.state.set(f.number, value);
          this.onChange();
        });
        body.append(el('div', { class: 'slider' }, [label, input, output]));
        this.inputs.set(f.number, { input, output });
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
