// The three.js side: one face mesh whose GPU buffers are allocated once per face and updated
// in place, a camera with OrbitControls, and a render-on-demand loop.

import * as THREE from 'three';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';

import { DeltaApplier } from './deltas.js';
import { computeNormalsInto } from './normals.js';
import { fillUniform } from './heatmap.js';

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

/** A face's geometry: neutral positions kept aside, live positions/normals/colours on the GPU. */
export class FaceModel {
  /**
   * @param {{positions: Float32Array, indices: Uint32Array, normals?: Float32Array|null,
   *          uvs?: Float32Array|null}} geometry  neutral geometry as the server sends it
   */
  constructor({ positions, indices, normals = null, uvs = null }) {
    this.vertexCount = positions.length / 3;
    this.neutral = new Float32Array(positions);
    this.indices = indices;
    const geometry = new THREE.BufferGeometry();
    this.position = new THREE.BufferAttribute(new Float32Array(positions), 3);
    this.position.setUsage(THREE.DynamicDrawUsage);
    this.normal = new THREE.BufferAttribute(new Float32Array(positions.length), 3);
    this.normal.setUsage(THREE.DynamicDrawUsage);
    this.color = new THREE.BufferAttribute(new Float32Array(positions.length), 3);
    fillUniform(this.color.array);
    geometry.setAttribute('position', this.position);
    geometry.setAttribute('normal', this.normal);
    geometry.setAttribute('color', this.color);
    if (uvs) geometry.setAttribute('uv', new THREE.BufferAttribute(uvs, 2));
    geometry.setIndex(new THREE.BufferAttribute(indices, 1));
    if (normals && normals.length === positions.length) {
      this.normal.array.set(normals);
    } else {
      computeNormalsInto(this.position.array, indices, this.normal.array);
    }
    geometry.computeBoundingSphere();
    geometry.computeBoundingBox();
    this.geometry = geometry;
    this.applier = new DeltaApplier(this.neutral);
    this.ring = ringBounds(indices, this.vertexCount);
    // Float range of positions written since the last upload; [Infinity, -Infinity) when clean.
    this.dirtyStart = Infinity;
    this.dirtyEnd = -Infinity;
    this.normalsStale = false;
  }

  /**
   * positions = neutral + deltas (V*3 float32, mesh units); no allocation.
   * The GPU upload and the normals happen in flush(), once per rendered frame.
   * @returns {number} floats written
   */
  applyDeltas(deltas) {
    const { start, count } = this.applier.apply(deltas, this.position.array);
    if (count > 0) {
      if (start < this.dirtyStart) this.dirtyStart = start;
      if (start + count > this.dirtyEnd) this.dirtyEnd = start + count;
      this.normalsStale = true;
    }
    return count;
  }

  /** Back to the neutral face (a new stream, a lost source). */
  resetToNeutral() {
    this.applier.reset(this.position.array);
    this.dirtyStart = 0;
    this.dirtyEnd = this.position.array.length;
    this.normalsStale = true;
  }

  /**
   * Push pending changes to the GPU buffers: one update range for positions, normals
   * recomputed and uploaded over the one-ring-expanded range. Returns true when anything changed.
   */
  flush() {
    if (this.dirtyEnd <= this.dirtyStart) return false;
    const start = this.dirtyStart;
    const end = this.dirtyEnd;
    this.position.addUpdateRange(start, end - start);
    this.position.needsUpdate = true;
    if (this.normalsStale) {
      computeNormalsInto(this.position.array, this.indices, this.normal.array);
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
    this.dirtyStart = Infinity;
    this.dirtyEnd = -Infinity;
    return true;
  }

  /** Replace the vertex colours (V*3 RGB) and upload them. */
  colorsChanged() {
    this.color.needsUpdate = true;
  }

  dispose() {
    this.geometry.dispose();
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
    this.controls = new OrbitControls(this.camera, this.renderer.domElement);
    this.controls.enableDamping = false;
    this.controls.addEventListener('change', () => this.requestRender());
    this.face = null;
    this.mesh = null;
    this.onRender = null; // callback(nowMs) for the HUD's rendered/s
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

  /** Show a new face (disposes the previous one) and frame the camera on it. */
  setFace(face) {
    if (this.mesh) {
      this.scene.remove(this.mesh);
      this.face.dispose();
    }
    this.face = face;
    this.mesh = new THREE.Mesh(face.geometry, this.material);
    this.scene.add(this.mesh);
    const sphere = face.geometry.boundingSphere;
    const distance = sphere.radius / Math.sin(THREE.MathUtils.degToRad(this.camera.fov / 2));
    this.controls.target.copy(sphere.center);
    this.camera.near = sphere.radius / 100;
    this.camera.far = distance * 10;
    this.camera.position.set(sphere.center.x, sphere.center.y, sphere.center.z + distance);
    this.camera.updateProjectionMatrix();
    this.controls.update();
    this.requestRender();
  }

  requestRender() {
    this.needsRender = true;
    if (this.rafPending) return;
    this.rafPending = true;
    requestAnimationFrame(() => this.frame());
  }

  frame() {
    this.rafPending = false;
    if (this.face) this.face.flush();
    if (!this.needsRender) return;
    this.needsRender = false;
    this.renderer.render(this.scene, this.camera);
    if (this.onRender) this.onRender(performance.now());
  }

  /** Render now (tests and screenshots want a frame that reflects the latest state). */
  renderNow() {
    if (this.face) this.face.flush();
    this.renderer.render(this.scene, this.camera);
    this.needsRender = false;
  }
}
