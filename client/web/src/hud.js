// HUD text from a FrameStats snapshot.

function fmt(value, digits = 1, unit = '') {
  return value === null || value === undefined || !Number.isFinite(value) ? '—' : `${value.toFixed(digits)}${unit}`;
}

function bytes(n) {
  if (!Number.isFinite(n) || n <= 0) return '—';
  return n >= 1024 ? `${(n / 1024).toFixed(1)} KiB` : `${Math.round(n)} B`;
}

/** @param {object} s FrameStats.snapshot(); @param {object} extra {mode, state, updateMs} */
export function hudText(s, extra = {}) {
  return [
    `${extra.state ?? ''}${extra.mode ? ` · ${extra.mode}` : ''}`,
    `frames in   ${fmt(s.inPerSec, 0, '/s')}  (${s.framesIn})`,
    `rendered    ${fmt(s.renderedPerSec, 0, '/s')}`,
    `latency     ${fmt(s.latencyMs, 1, ' ms')}`,
    `drops       ${s.drops}`,
    `bytes/frame ${bytes(s.bytesPerFrame)}`,
    `codec       ${s.codec || '—'}`,
    `update      ${fmt(extra.updateMs, 3, ' ms')}`,
  ].join('\n');
}
