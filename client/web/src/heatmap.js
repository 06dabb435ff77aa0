// Feature-point weights as vertex colours.

/** Colour stops of a perceptually ordered ramp (dark blue → teal → yellow), RGB in [0, 1]. */
const STOPS = [
  [0.0, [0.12, 0.13, 0.35]],
  [0.25, [0.16, 0.35, 0.6]],
  [0.5, [0.13, 0.6, 0.55]],
  [0.75, [0.55, 0.8, 0.3]],
  [1.0, [0.99, 0.9, 0.15]],
];

/** RGB for `t` in [0, 1] (clamped), written to `out` at `offset`. */
export function rampInto(t, out, offset) {
  const x = t <= 0 ? 0 : t >= 1 ? 1 : t;
  let k = 1;
  while (k < STOPS.length - 1 && STOPS[k][0] < x) k += 1;
  const [t0, c0] = STOPS[k - 1];
  const [t1, c1] = STOPS[k];
  const u = (x - t0) / (t1 - t0);
  out[offset] = c0[0] + u * (c1[0] - c0[0]);
  out[offset + 1] = c0[1] + u * (c1[1] - c0[1]);
  out[offset + 2] = c0[2] + u * (c1[2] - c0[2]);
}

/**
 * Fill `colors` (V*3, RGB in [0, 1]) from per-vertex `weights` (V).
 * Weights are normalised by their maximum so a feature point with a small region still spans
 * the whole ramp; non-finite weights are treated as 0. Returns {max, nonZero}.
 */
export function weightsToColors(weights, colors) {
  let max = 0;
  let nonZero = 0;
  for (let i = 0; i < weights.length; i += 1) {
    const w = weights[i];
    if (Number.isFinite(w) && w > 0) {
      nonZero += 1;
      if (w > max) max = w;
    }
  }
  const scale = max > 0 ? 1 / max : 0;
  for (let i = 0; i < weights.length; i += 1) {
    const w = weights[i];
    rampInto(Number.isFinite(w) && w > 0 ? w * scale : 0, colors, i * 3);
  }
  return { max, nonZero };
}

/** Fill `colors` with one neutral skin tone. */
export function fillUniform(colors, rgb = [0.86, 0.72, 0.64]) {
  for (let i = 0; i < colors.length; i += 3) {
    colors[i] = rgb[0];
    colors[i + 1] = rgb[1];
    colors[i + 2] = rgb[2];
  }
}
