// positions = neutral + delta, written only over the vertices that can have changed.
//
// A vertex can change when its delta is non-zero now or was non-zero in the previous frame
// (it must be put back to neutral), so the range written is the union of the two non-zero
// ranges. The range is what the GPU upload (BufferAttribute.addUpdateRange) is limited to.

/**
 * The smallest vertex-aligned float range [start, end) holding every non-zero entry.
 * Scans from both ends and stops at the first non-zero, so it is cheap on dense deltas.
 * @param {Float32Array} d (V*3)
 * @returns {[number, number]} [start, end) in floats; [0, 0] when all zero
 */
export function nonZeroRange(d) {
  let lo = 0;
  const n = d.length;
  while (lo < n && d[lo] === 0) lo += 1;
  if (lo === n) return [0, 0];
  let hi = n - 1;
  while (hi > lo && d[hi] === 0) hi -= 1;
  const start = lo - (lo % 3);
  const end = hi + 3 - (hi % 3);
  return [start, end];
}

export class DeltaApplier {
  /** @param {Float32Array} neutral (V*3) neutral positions; kept by reference, never written */
  constructor(neutral) {
    this.neutral = neutral;
    this.prevStart = 0;
    this.prevEnd = 0;
  }

  /**
   * Write `positions = neutral + deltas` over the range that can have changed.
   * @param {Float32Array} deltas (V*3)
   * @param {Float32Array} positions (V*3) the geometry's position array, updated in place
   * @returns {{start: number, count: number}} the float range written (count 0: nothing to do)
   */
  apply(deltas, positions) {
    const neutral = this.neutral;
    if (deltas.length !== neutral.length) {
      throw new RangeError(`delta frame has ${deltas.length / 3} vertices, the face has ${neutral.length / 3}`);
    }
    const [curStart, curEnd] = nonZeroRange(deltas);
    let start = curStart;
    let end = curEnd;
    if (this.prevEnd > this.prevStart) {
      if (end > start) {
        start = Math.min(start, this.prevStart);
        end = Math.max(end, this.prevEnd);
      } else {
        start = this.prevStart;
        end = this.prevEnd;
      }
    }
    for (let i = start; i < end; i += 1) positions[i] = neutral[i] + deltas[i];
    this.prevStart = curStart;
    this.prevEnd = curEnd;
    return { start, count: end - start };
  }

  /** Put every vertex back to neutral (e.g. on a new stream). */
  reset(positions) {
    positions.set(this.neutral);
    this.prevStart = 0;
    this.prevEnd = 0;
  }
}
