// The feature points of the face on screen, as markers coloured by confidence, and dragging one
// over the surface to fix it: the pointer's ray is cast onto the face mesh, and the point takes
// the hit triangle's corner nearest the hit (a feature point is a vertex, docs/FDP.md).

import * as THREE from 'three';

/** Marker colours (RGB in [0, 1]) by how sure `fdp auto` was of a point. */
export const CONFIDENCE_COLORS = {
  high: [0.25, 0.85, 0.35], // >= 0.8
  medium: [0.98, 0.78, 0.2], // >= 0.5
  low: [0.95, 0.25, 0.2], // < 0.5: `fdp check` lists these for review
  hand: [0.45, 0.7, 1.0], // placed by hand (no confidence)
  edited: [0.95, 0.4, 0.95], // moved in this page, not saved yet
};

/** The colour key of a point: its confidence band, or "edited" once the user moved it. */
export function confidenceKey(confidence, edited = false) {
  if (edited) return 'edited';
  if (confidence === null || confidence === undefined) return 'hand';
  if (confidence >= 0.8) return 'high';
  if (confidence >= 0.5) return 'medium';
  return 'low';
}

/** The vertex a draw vertex shows (split draw vertices are appended after the V vertices). */
export function sourceVertex(face, drawIndex) {
  return drawIndex < face.vertexCount ? drawIndex : face.split.source[drawIndex - face.vertexCount];
}

/**
 * Of a hit triangle's three draw vertices (a, b, c), the vertex nearest `point` (a Vector3 on
 * the surface), by the live positions.
 */
export function nearestCorner(face, drawCorners, point) {
  let best = -1;
  let bestD = Infinity;
  for (const d of drawCorners) {
    const v = sourceVertex(face, d);
    const p = face.live;
    const dist = (p[3 * v] - point.x) ** 2 + (p[3 * v + 1] - point.y) ** 2 + (p[3 * v + 2] - point.z) ** 2;
    if (dist < bestD) {
      bestD = dist;
      best = v;
    }
  }
  return best;
}

export class PointEditor {
  /**
   * @param {import('./viewer.js').Viewer} viewer
   * @param {{onDrop: (label: string, vertex: number) => void, onSelect?: (label: string) => void}} hooks
   */
  constructor(viewer, { onDrop, onSelect = () => {} }) {
    this.viewer = viewer;
    this.onDrop = onDrop;
    this.onSelect = onSelect;
    this.points = []; // [{label, vertex, confidence, edited}]
    this.enabled = false;
    this.dragging = null;
    this.pending = null; // the latest pointer position not cast yet
    this.raycaster = new THREE.Raycaster();
    this.object = null;
    this.pickRadius = 14; // px
    const canvas = viewer.renderer.domElement;
    canvas.addEventListener('pointerdown', (e) => this.down(e), { capture: true });
    canvas.addEventListener('pointermove', (e) => this.move(e));
    canvas.addEventListener('pointerup', (e) => this.up(e));
    canvas.addEventListener('pointercancel', (e) => this.up(e));
  }

  /** Show `points` ([{label, vertex, confidence}]) on the face on screen. */
  setPoints(points) {
    this.points = points.map((p) => ({ ...p, edited: false }));
    this.build();
  }

  setEnabled(on) {
    this.enabled = on;
    if (this.object) this.object.visible = on;
    this.viewer.requestRender();
  }

  build() {
    if (this.object) {
      this.viewer.scene.remove(this.object);
      this.object.geometry.dispose();
      this.object.material.dispose();
      this.object = null;
    }
    const face = this.viewer.face;
    if (!face || !this.points.length) return;
    const geometry = new THREE.BufferGeometry();
    geometry.setAttribute('position', new THREE.BufferAttribute(new Float32Array(this.points.length * 3), 3));
    geometry.setAttribute('color', new THREE.BufferAttribute(new Float32Array(this.points.length * 3), 3));
    const material = new THREE.PointsMaterial({ size: 9, sizeAttenuation: false, vertexColors: true, depthTest: true });
    this.object = new THREE.Points(geometry, material);
    this.object.frustumCulled = false;
    this.object.renderOrder = 1;
    this.object.visible = this.enabled;
    this.viewer.scene.add(this.object);
    this.update();
  }

  /** Markers on their vertices' live positions, lifted along the normal so they stay in view. */
  update() {
    const face = this.viewer.face;
    if (!this.object || !face) return;
    const lift = 0.006 * face.geometry.boundingSphere.radius;
    const pos = this.object.geometry.getAttribute('position');
    const col = this.object.geometry.getAttribute('color');
    this.points.forEach((p, i) => {
      const v = 3 * p.vertex;
      for (let c = 0; c < 3; c += 1) pos.array[3 * i + c] = face.live[v + c] + lift * face.liveNormals[v + c];
      col.array.set(CONFIDENCE_COLORS[confidenceKey(p.confidence, p.edited)], 3 * i);
    });
    pos.needsUpdate = true;
    col.needsUpdate = true;
  }

  /** A vertex's position on the page (CSS pixels), for picking and for tests. */
  screenOf(vertex) {
    const face = this.viewer.face;
    const canvas = this.viewer.renderer.domElement;
    const rect = canvas.getBoundingClientRect();
    const p = new THREE.Vector3(face.live[3 * vertex], face.live[3 * vertex + 1], face.live[3 * vertex + 2]);
    p.project(this.viewer.camera);
    return [rect.left + ((p.x + 1) / 2) * rect.width, rect.top + ((1 - p.y) / 2) * rect.height];
  }

  /** The point whose marker is nearest the pointer, within the pick radius, or null. */
  pick(clientX, clientY) {
    let best = null;
    let bestD = this.pickRadius;
    for (const p of this.points) {
      const [x, y] = this.screenOf(p.vertex);
      const d = Math.hypot(x - clientX, y - clientY);
      if (d <= bestD) {
        bestD = d;
        best = p;
      }
    }
    return best;
  }

  /** The face vertex under the pointer (the ray cast onto the mesh), or -1. */
  vertexAt(clientX, clientY) {
    const canvas = this.viewer.renderer.domElement;
    const rect = canvas.getBoundingClientRect();
    const ndc = new THREE.Vector2(((clientX - rect.left) / rect.width) * 2 - 1, 1 - ((clientY - rect.top) / rect.height) * 2);
    this.raycaster.setFromCamera(ndc, this.viewer.camera);
    const [hit] = this.raycaster.intersectObject(this.viewer.mesh, false);
    if (!hit || !hit.face) return -1;
    return nearestCorner(this.viewer.face, [hit.face.a, hit.face.b, hit.face.c], hit.point);
  }

  down(event) {
    if (!this.enabled || event.button !== 0) return;
    const point = this.pick(event.clientX, event.clientY);
    if (!point) return; // not on a marker: the camera turns as usual
    event.stopImmediatePropagation(); // OrbitControls must not turn the camera under the drag
    event.preventDefault();
    this.dragging = point;
    this.viewer.controls.enabled = false;
    this.viewer.renderer.domElement.setPointerCapture(event.pointerId);
    this.onSelect(point.label);
  }

  /** Pointer moves while dragging are cast once per frame (a cast costs ~50 ms at 200k
   *  triangles): the latest position wins. */
  move(event) {
    if (!this.dragging) return;
    const first = this.pending === null;
    this.pending = [event.clientX, event.clientY];
    if (first) requestAnimationFrame(() => this.follow());
  }

  follow() {
    if (!this.dragging || this.pending === null) return;
    const [x, y] = this.pending;
    this.pending = null;
    const vertex = this.vertexAt(x, y);
    if (vertex < 0 || vertex === this.dragging.vertex) return;
    if (this.points.some((p) => p !== this.dragging && p.vertex === vertex)) return; // one point per vertex
    this.dragging.vertex = vertex;
    this.dragging.edited = true;
    this.update();
    this.viewer.requestRender();
  }

  up(event) {
    if (!this.dragging) return;
    this.pending = [event.clientX, event.clientY]; // the drop lands where the pointer let go
    this.follow();
    const point = this.dragging;
    this.dragging = null;
    this.viewer.controls.enabled = true;
    if (this.viewer.renderer.domElement.hasPointerCapture(event.pointerId)) {
      this.viewer.renderer.domElement.releasePointerCapture(event.pointerId);
    }
    if (point.edited) this.onDrop(point.label, point.vertex);
  }

  /** The points moved in this page: {label: vertex}. */
  edits() {
    return Object.fromEntries(this.points.filter((p) => p.edited).map((p) => [p.label, p.vertex]));
  }
}
