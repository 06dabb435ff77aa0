// Vertex normals recomputed in place: area-weighted face normals accumulated per vertex.
//
// three.js' computeVertexNormals() does the same sum but walks the geometry through attribute
// accessors; on a 10k-vertex face the plain typed-array loop below is several times faster and
// allocates nothing, which is what a per-frame update needs.

/**
 * Recompute `normals` from `positions` and `indices`.
 * @param {Float32Array} positions (V*3) vertex positions
 * @param {Uint32Array|Uint16Array} indices (F*3) triangle vertex indices
 * @param {Float32Array} normals (V*3) output, overwritten with unit normals
 */
export function computeNormalsInto(positions, indices, normals) {
  normals.fill(0);
  const n = indices.length;
  for (let k = 0; k < n; k += 3) {
    const a = indices[k] * 3;
    const b = indices[k + 1] * 3;
    const c = indices[k + 2] * 3;
    const ax = positions[a], ay = positions[a + 1], az = positions[a + 2];
    const e1x = positions[b] - ax, e1y = positions[b + 1] - ay, e1z = positions[b + 2] - az;
    const e2x = positions[c] - ax, e2y = positions[c + 1] - ay, e2z = positions[c + 2] - az;
    // The cross product's length is twice the area, so bigger triangles weigh more.
    const nx = e1y * e2z - e1z * e2y;
    const ny = e1z * e2x - e1x * e2z;
    const nz = e1x * e2y - e1y * e2x;
    normals[a] += nx; normals[a + 1] += ny; normals[a + 2] += nz;
    normals[b] += nx; normals[b + 1] += ny; normals[b + 2] += nz;
    normals[c] += nx; normals[c + 1] += ny; normals[c + 2] += nz;
  }
  const m = normals.length;
  for (let i = 0; i < m; i += 3) {
    const x = normals[i], y = normals[i + 1], z = normals[i + 2];
    const len = Math.sqrt(x * x + y * y + z * z);
    if (len > 0) {
      const inv = 1 / len;
      normals[i] = x * inv; normals[i + 1] = y * inv; normals[i + 2] = z * inv;
    }
  }
}
