// UV seams at draw time: a textured face's UVs come per triangle corner (PROTOCOL.md §3.4.1),
// so a vertex on a seam has several. The GPU wants one UV per vertex, so each distinct
// (vertex, UV) pair gets its own draw vertex; the first UV of vertex i keeps draw vertex i, the
// others are appended after the V vertices. Positions, normals and colours stay per vertex
// (the deltas of every frame are V*3), and each appended draw vertex copies its vertex's values:
// a vertex split for its UVs moves as one, and shading stays smooth across the seam.

/**
 * The draw vertices of a mesh with UVs per corner.
 * @param {Uint32Array} indices (F*3) triangle vertex indices
 * @param {Float32Array} cornerUvs (F*3*2) the UV of each corner, in `indices` order
 * @param {number} vertexCount V
 * @returns {{drawCount: number, source: Uint32Array, drawIndices: Uint32Array, uvs: Float32Array}}
 *   drawCount D >= V; source (D - V): the vertex each appended draw vertex copies; drawIndices
 *   (F*3) the triangles over draw vertices; uvs (D*2)
 */
export function splitCorners(indices, cornerUvs, vertexCount) {
  const n = indices.length;
  if (cornerUvs.length !== n * 2) {
    throw new RangeError(`corner UVs: ${cornerUvs.length / 2} corners for ${n} triangle corners`);
  }
  const firstUv = new Float32Array(vertexCount * 2);
  const seen = new Uint8Array(vertexCount);
  const head = new Int32Array(vertexCount).fill(-1); // first appended draw vertex of vertex i
  const next = []; // next appended draw vertex of the same vertex, per appended one
  const source = [];
  const extraUv = [];
  const drawIndices = new Uint32Array(n);
  for (let k = 0; k < n; k += 1) {
    const v = indices[k];
    const u = cornerUvs[2 * k];
    const w = cornerUvs[2 * k + 1];
    if (!seen[v]) {
      seen[v] = 1;
      firstUv[2 * v] = u;
      firstUv[2 * v + 1] = w;
      drawIndices[k] = v;
      continue;
    }
    if (firstUv[2 * v] === u && firstUv[2 * v + 1] === w) {
      drawIndices[k] = v;
      continue;
    }
    let d = head[v];
    while (d !== -1 && !(extraUv[2 * (d - vertexCount)] === u && extraUv[2 * (d - vertexCount) + 1] === w)) {
      d = next[d - vertexCount];
    }
    if (d === -1) {
      d = vertexCount + source.length;
      source.push(v);
      extraUv.push(u, w);
      next.push(head[v]);
      head[v] = d;
    }
    drawIndices[k] = d;
  }
  const drawCount = vertexCount + source.length;
  const uvs = new Float32Array(drawCount * 2);
  uvs.set(firstUv);
  uvs.set(extraUv, vertexCount * 2);
  return { drawCount, source: Uint32Array.from(source), drawIndices, uvs };
}

/**
 * Copy each appended draw vertex's values from its vertex: `array` holds D items of `width`
 * floats, the first V per vertex.
 */
export function copyToSplits(array, source, vertexCount, width = 3) {
  for (let e = 0; e < source.length; e += 1) {
    const from = source[e] * width;
    const to = (vertexCount + e) * width;
    for (let c = 0; c < width; c += 1) array[to + c] = array[from + c];
  }
}
