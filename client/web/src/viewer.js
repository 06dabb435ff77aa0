// The three.js side: one face mesh whose GPU buffers are allocated once per face and updated
// in place, a camera with OrbitControls, and a render-on-demand loop.

import * as THREE from 'three';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';

import { DeltaApplier } from './deltas.js';
import { computeNormalsInto } from './normals.js';
import { frameDistance, usedBounds } from './framing.js';
import { fillUniform } from './heatmap.js';
import { copyToSplits, splitCorners } from './seams.js';

/**
 * For each vertex, the lowest and highest vertex index in its one-ring (itself included).
 * A vertex normal depends on its incident triangles, so when positions [a, b) move, normals
 * change over [min ringLo[a..b), max ringHi[a..b)) — the range we upload after recomputing.
 */
function ringBounds(indices, vertexCount) {
  const lo = new Uint32Array(vertexCount);
  const hi = new Uint32Array(vertexCount);
  for (let v = 0; v < vertexCount; v += 1) {
    lo[v] = v;
    hi[v] = v;
  }
  for (let k = 0; k < indices.length; k += 3) {
    const a = indices[k], b = indices[k + 1], c = indices[k + 2];
    const mn = Math.min(a, b, c);
    const mx = Math.max(a, b, c);
    if (mn < lo[a]) lo[a] = mn;
    if (mn < lo[b]) lo[b] = mn;
    if (mn < lo[c]) lo[c] = mn;
    if (mx > hi[a]) hi[a] = mx;
    if (mx > hi[b]) hi[b] = mx;
    if (mx > hi[c]) hi[c] = mx;
  }
  return { lo, hi };
}

/**
 * A face's geometry: neutral positions kept aside, live positions/normals/colours on the GPU.
 *
 * Per-vertex arrays (V*3) are the first V entries of the GPU buffers: `live` (positions),
 * `liveNormals`, `vertexColors`. A textured face with UVs per corner has more draw vertices
 * than vertices (seams.js); the extra ones copy their vertex's values on every flush.
 */
export class FaceModel {
  /**
   * @param {{positions: Float32Array, indices: Uint32Array, normals?: Float32Array|null,
   *          uvs?: Float32Array|null, cornerUvs?: Float32Array|null}} geometry  neutral
   *   geometry as the server sends it (api.parseGeometry)
   */
  constructor({ positions, indices, normals = null, uvs = null, cornerUvs = null }) {
    const V = positions.length / 3;
    this.vertexCount = V;
    this.neutral = new Float32Array(positions);
    this.indices = indices;
    this.split = cornerUvs ? splitCorners(indices, cornerUvs, V) : null;
    const D = this.split ? this.split.drawCount : V;
    this.drawCount = D;
    const geometry = new THREE.BufferGeometry();
    this.position = new THREE.BufferAttribute(new Float32Array(D * 3), 3);
    this.position.setUsage(THREE.DynamicDrawUsage);
    this.normal = new THREE.BufferAttribute(new Float32Array(D * 3), 3);
    this.normal.setUsage(THREE.DynamicDrawUsage);
    this.color = new THREE.BufferAttribute(new Float32Array(D * 3), 3);
    this.live = this.position.array.subarray(0, V * 3);
    this.liveNormals = this.normal.array.subarray(0, V * 3);
    this.vertexColors = this.color.array.subarray(0, V * 3);
    this.live.set(positions);
    fillUniform(this.color.array);
    geometry.setAttribute('position', this.position);
    geometry.setAttribute('normal', this.normal);
    geometry.setAttribute('color', this.color);
    const drawUvs = this.split ? this.split.uvs : uvs;
    if (drawUvs) geometry.setAttribute('uv', new THREE.BufferAttribute(drawUvs, 2));
    geometry.setIndex(new THREE.BufferAttribute(this.split ? this.split.drawIndices : indices, 1));
    if (normals && normals.length === positions.length) {
      this.liveNormals.set(normals);
    } else {
      computeNormalsInto(this.live, indices, this.liveNormals);
    }
    this.copySplits();
    geometry.computeBoundingSphere();
    geometry.computeBoundingBox();
    this.geometry = geometry;
    this.texture = null; // a THREE.Texture once the face's image is loaded
    this.applier = new DeltaApplier(this.neutral);
    this.ring = ringBounds(indices, V);
    // Float range of positions written since the last upload; [Infinity, -Infinity) when clean.
    this.dirtyStart = Infinity;
    this.dirtyEnd = -Infinity;
    this.normalsStale = false;
  }

  /** The split draw vertices take their vertex's position and normal (and colour). */
  copySplits(colors = false) {
    if (!this.split) return;
    const { source } = this.split;
    copyToSplits(this.position.array, source, this.vertexCount);
    copyToSplits(this.normal.array, source, this.vertexCount);
    if (colors) copyToSplits(this.color.array, source, this.vertexCount);
  }

  /**
   * positions = neutral + deltas (V*3 float32, mesh units); no allocation.
   * The GPU upload and the normals happen in flush(), once per rendered frame.
   * @returns {number} floats written
   */
  applyDeltas(deltas) {
    const { start, count } = this.applier.apply(deltas, this.live);
    if (count > 0) {
      if (start < this.dirtyStart) this.dirtyStart = start;
      if (start + count > this.dirtyEnd) this.dirtyEnd = start + count;
      this.normalsStale = true;
    }
    return count;
  }

  /** Back to the neutral face (a new stream, a lost source). */
  resetToNeutral() {
    this.applier.reset(this.live);
    this.dirtyStart = 0;
    this.dirtyEnd = this.live.length;
    this.normalsStale = true;
  }

  /**
   * Push pending changes to the GPU buffers: one update range for positions, normals
   * recomputed and uploaded over the one-ring-expanded range (and the split draw vertices'
   * copies, after the V vertices). Returns true when anything changed.
   */
  flush() {
    if (this.dirtyEnd <= this.dirtyStart) return false;
    const start = this.dirtyStart;
    const end = this.dirtyEnd;
    this.position.addUpdateRange(start, end - start);
    this.position.needsUpdate = true;
    if (this.normalsStale) {
      computeNormalsInto(this.live, this.indices, this.liveNormals);
      let lo = Infinity;
      let hi = -Infinity;
      const { lo: ringLo, hi: ringHi } = this.ring;
      for (let v = start / 3; v < end / 3; v += 1) {
        if (ringLo[v] < lo) lo = ringLo[v];
        if (ringHi[v] > hi) hi = ringHi[v];
      }
      this.normal.addUpdateRange(lo * 3, (hi + 1 - lo) * 3);
      this.normal.needsUpdate = true;
      this.normalsStale = false;
    }
    if (this.split && this.split.source.length) {
      this.copySplits();
      const tail = this.vertexCount * 3;
      this.position.addUpdateRange(tail, this.drawCount * 3 - tail);
      this.normal.addUpdateRange(tail, this.drawCount * 3 - tail);
      this.normal.needsUpdate = true;
    }
    this.dirtyStart = Infinity;
    this.dirtyEnd = -Infinity;
    return true;
  }

  /**
   * What the split draw vertices show (tests): how many there are, and the largest distance
   * between one's position (as last flushed) and its vertex's live position, mesh units.
   */
  splitReport() {
    const splits = this.split ? this.split.source.length : 0;
    let gap = 0;
    const pos = this.position.array;
    for (let e = 0; e < splits; e += 1) {
      const a = this.split.source[e] * 3;
      const b = (this.vertexCount + e) * 3;
      gap = Math.max(gap, Math.hypot(pos[a] - pos[b], pos[a + 1] - pos[b + 1], pos[a + 2] - pos[b + 2]));
    }
    return { drawVertices: this.drawCount, splits, gap };
  }

  /** The vertex colours (vertexColors, V*3 RGB) were replaced: copy and upload them. */
  colorsChanged() {
    if (this.split) copyToSplits(this.color.array, this.split.source, this.vertexCount);
    this.color.needsUpdate = true;
  }

  dispose() {
    this.geometry.dispose();
    if (this.texture) this.texture.dispose();
  }
}

/**
 * A THREE.Texture of an encoded image (a Blob from api.texture): UV v runs up the image, as
 * three.js' default flipY reads it.
 */
export async function loadTexture(blob) {
  const url = URL.createObjectURL(blob);
  try {
    const image = new Image();
    image.src = url;
    await image.decode();
    const texture = new THREE.Texture(image);
    texture.colorSpace = THREE.SRGBColorSpace;
    texture.anisotropy = 4;
    texture.needsUpdate = true;
    return texture;
  } finally {
    URL.revokeObjectURL(url);
  }
}

export class Viewer {
  /** @param {HTMLElement} container */
  constructor(container) {
    this.container = container;
    this.renderer = new THREE.WebGLRenderer({ antialias: true });
    this.renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
    container.appendChild(this.renderer.domElement);
    this.scene = new THREE.Scene();
    this.scene.background = new THREE.Color(0x1d2026);
    this.camera = new THREE.PerspectiveCamera(35, 1, 0.01, 1000);
    this.scene.add(new THREE.HemisphereLight(0xffffff, 0x404050, 1.6));
    const key = new THREE.DirectionalLight(0xffffff, 1.8);
    key.position.set(0.6, 0.8, 1);
    this.scene.add(key);
    this.material = new THREE.MeshStandardMaterial({
      vertexColors: true,
      roughness: 0.7,
      metalness: 0,
      side: THREE.DoubleSide,
    });
    this.textured = null; // the material of the face's texture, when it has one
    this.heatmapOn = false;
    this.controls = new OrbitControls(this.camera, this.renderer.domElement);
    this.controls.enableDamping = false;
    this.controls.addEventListener('change', () => this.requestRender());
    this.face = null;
    this.mesh = null;
    this.onRender = null; // callback(nowMs) for the HUD's rendered/s
    this.onFlush = null; // callback() after the face's positions changed (markers follow them)
    this.needsRender = true;
    this.rafPending = false;
    this.resizeObserver = new ResizeObserver(() => this.resize());
    this.resizeObserver.observe(container);
    this.resize();
  }

  resize() {
    const w = Math.max(1, this.container.clientWidth);
    const h = Math.max(1, this.container.clientHeight);
    this.renderer.setSize(w, h, false);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this.requestRender();
  }

  /** Show a new face (disposes the previous one) and frame the camera on the vertices its
   *  triangles use (framing.js). */
  setFace(face) {
    if (this.mesh) {
      this.scene.remove(this.mesh);
      this.face.dispose();
    }
    this.face = face;
    if (this.textured) this.textured.dispose();
    this.textured = face.texture
      ? new THREE.MeshStandardMaterial({ map: face.texture, roughness: 0.8, metalness: 0, side: THREE.DoubleSide })
      : null;
    this.heatmapOn = false;
    this.mesh = new THREE.Mesh(face.geometry, this.textured ?? this.material);
    this.scene.add(this.mesh);
    const { center, radius } = usedBounds(face.neutral, face.indices);
    const distance = frameDistance(radius, this.camera.fov, this.camera.aspect);
    this.framed = { center, radius };
    this.controls.target.set(center[0], center[1], center[2]);
    this.camera.near = radius / 100;
    this.camera.far = distance * 10;
    this.camera.position.set(center[0], center[1], center[2] + distance);
    this.camera.updateProjectionMatrix();
    this.controls.update();
    this.requestRender();
  }

  /**
   * Vertex colours (a weights heat-map) instead of the texture, or the texture again. A face
   * without a texture always shows its vertex colours (the skin tone, or the heat-map).
   */
  showHeatmap(on) {
    this.heatmapOn = on;
    if (this.mesh) this.mesh.material = on || !this.textured ? this.material : this.textured;
    this.requestRender();
  }

  requestRender() {
    this.needsRender = true;
    if (this.rafPending) return;
    this.rafPending = true;
    requestAnimationFrame(() => this.frame());
  }

  flushFace() {
    if (this.face && this.face.flush() && this.onFlush) this.onFlush();
  }

  frame() {
    this.rafPending = false;
    this.flushFace();
    if (!this.needsRender) return;
    this.needsRender = false;
    this.renderer.render(this.scene, this.camera);
    if (this.onRender) this.onRender(performance.now());
  }

  /** Render now (tests and screenshots want a frame that reflects the latest state). */
  renderNow() {
    this.flushFace();
    this.renderer.render(this.scene, this.camera);
    this.needsRender = false;
  }
}
