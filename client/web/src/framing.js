// Where the camera looks and from how far: the face's triangles decide, not its vertex list.
// A head's file may carry vertices no triangle uses (the Greta head's bounding-box corners);
// framing them shrank the face to 40 % of the view. Pure, for the node tests.

/**
 * Centre and radius of the vertices the triangles use.
 * @param {Float32Array} positions (V*3) mesh units
 * @param {Uint32Array} indices (F*3) vertex indices
 * @returns {{center: number[], radius: number, used: number}} the centre of their bounding
 *   box, the largest distance from it to one of them (mesh units), and how many there are;
 *   all vertices when there is no triangle
 */
export function usedBounds(positions, indices) {
  const V = positions.length / 3;
  let used = new Uint8Array(V);
  for (let k = 0; k < indices.length; k += 1) used[indices[k]] = 1;
  if (indices.length === 0) used = new Uint8Array(V).fill(1);
  const lo = [Infinity, Infinity, Infinity];
  const hi = [-Infinity, -Infinity, -Infinity];
  let count = 0;
  for (let v = 0; v < V; v += 1) {
    if (!used[v]) continue;
    count += 1;
    for (let a = 0; a < 3; a += 1) {
      const x = positions[v * 3 + a];
      if (x < lo[a]) lo[a] = x;
      if (x > hi[a]) hi[a] = x;
    }
  }
  if (count === 0) return { center: [0, 0, 0], radius: 1, used: 0 };
  const center = lo.map((l, a) => (l + hi[a]) / 2);
  let r2 = 0;
  for (let v = 0; v < V; v += 1) {
    if (!used[v]) continue;
    const dx = positions[v * 3] - center[0];
    const dy = positions[v * 3 + 1] - center[1];
    const dz = positions[v * 3 + 2] - center[2];
    r2 = Math.max(r2, dx * dx + dy * dy + dz * dz);
  }
  return { center, radius: Math.max(Math.sqrt(r2), 1e-6), used: count };
}

/** Room around the framed sphere: the face's front is nearer the camera than the sphere's
 *  centre, so perspective draws it larger than the sphere's outline. */
export const FRAME_MARGIN = 1.1;

/**
 * How far a perspective camera stands from a sphere's centre to fit it whole, with
 * FRAME_MARGIN to spare, across the narrower of the view's two angles.
 * @param {number} radius mesh units
 * @param {number} fovDeg vertical field of view, degrees
 * @param {number} aspect width / height
 * @returns {number} mesh units
 */
export function frameDistance(radius, fovDeg, aspect) {
  const halfV = (fovDeg * Math.PI) / 360;
  const halfH = Math.atan(Math.tan(halfV) * aspect);
  return (FRAME_MARGIN * radius) / Math.sin(Math.min(halfV, halfH));
}
