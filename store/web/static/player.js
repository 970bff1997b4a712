// The 3D skeleton player: three.js lines between parent and child joints, a floor grid,
// an orbit camera, optional centre of mass (with its floor projection) and base of support.
// The server sends positions in metres, Y up (GET /api/motions/{id}/track).
import * as THREE from "three";
import { OrbitControls } from "three/addons/controls/OrbitControls.js";

const COLORS = [0x9fd3ff, 0xffa94d];

// A floor grid of short segments, one per cell edge: software WebGL (SwiftShader, as in the
// headless tests) drops whole lines that pass behind the camera, and a GridHelper's lines
// span the floor; short segments are clipped one by one like triangles.
function floorGrid(size, step) {
  const n = Math.round(size / step);
  const h = size / 2;
  const pts = [];
  for (let i = 0; i <= n; i++) {
    const u = -h + i * step;
    for (let j = 0; j < n; j++) {
      const a = -h + j * step;
      pts.push(u, 0, a, u, 0, a + step, a, 0, u, a + step, 0, u);
    }
  }
  const geo = new THREE.BufferGeometry();
  geo.setAttribute("position", new THREE.Float32BufferAttribute(pts, 3));
  return new THREE.LineSegments(geo, new THREE.LineBasicMaterial({ color: 0x4d5b6a }));
}

// Andrew's monotone chain: the base of support is the hull of the points in contact.
function convexHull(points) {
  const p = [...points].sort((a, b) => a[0] - b[0] || a[1] - b[1]);
  if (p.length < 3) return p;
  const cross = (o, a, b) => (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]);
  const lower = [];
  for (const q of p) {
    while (lower.length >= 2 && cross(lower[lower.length - 2], lower[lower.length - 1], q) <= 0) lower.pop();
    lower.push(q);
  }
  const upper = [];
  for (const q of p.reverse()) {
    while (upper.length >= 2 && cross(upper[upper.length - 2], upper[upper.length - 1], q) <= 0) upper.pop();
    upper.push(q);
  }
  return lower.slice(0, -1).concat(upper.slice(0, -1));
}

class Skeleton {
  constructor(scene, track, color) {
    this.track = track;
    const h = track.header;
    this.n = h.n_frames;
    this.nodes = h.joints.length;
    this.pos = track.arrays.positions.data;
    this.bones = [];
    h.parents.forEach((p, i) => { if (p >= 0) this.bones.push([p, i]); });
    const geo = new THREE.BufferGeometry();
    geo.setAttribute("position", new THREE.BufferAttribute(new Float32Array(this.bones.length * 6), 3));
    this.lines = new THREE.LineSegments(geo, new THREE.LineBasicMaterial({ color }));
    const jgeo = new THREE.BufferGeometry();
    jgeo.setAttribute("position", new THREE.BufferAttribute(new Float32Array(this.nodes * 3), 3));
    this.joints = new THREE.Points(jgeo, new THREE.PointsMaterial({ color, size: 0.035 }));
    scene.add(this.lines, this.joints);
    this.com = track.arrays.com ? track.arrays.com.data : null;
    if (this.com) {
      this.comBall = new THREE.Mesh(new THREE.SphereGeometry(0.03, 12, 8),
        new THREE.MeshBasicMaterial({ color: 0xffe066 }));
      const drop = new THREE.BufferGeometry();
      drop.setAttribute("position", new THREE.BufferAttribute(new Float32Array(6), 3));
      this.comDrop = new THREE.Line(drop, new THREE.LineDashedMaterial({ color: 0xffe066, dashSize: 0.04, gapSize: 0.03 }));
      this.feet = track.arrays.feet.data;
      this.contact = track.arrays.contact.data;
      this.nFeet = track.arrays.contact.shape[1];
      const loop = new THREE.BufferGeometry();
      loop.setAttribute("position", new THREE.BufferAttribute(new Float32Array(this.nFeet * 3), 3));
      this.bosLoop = new THREE.LineLoop(loop, new THREE.LineBasicMaterial({ color: 0x69db7c }));
      scene.add(this.comBall, this.comDrop, this.bosLoop);
    }
  }

  setBalance(on) {
    for (const o of [this.comBall, this.comDrop, this.bosLoop]) if (o) o.visible = on;
  }

  show(frame) {
    const f = Math.max(0, Math.min(this.n - 1, frame));
    const base = f * this.nodes * 3;
    const p = this.pos;
    const line = this.lines.geometry.attributes.position.array;
    this.bones.forEach(([a, b], k) => {
      for (let c = 0; c < 3; c++) {
        line[k * 6 + c] = p[base + a * 3 + c];
        line[k * 6 + 3 + c] = p[base + b * 3 + c];
      }
    });
    this.lines.geometry.attributes.position.needsUpdate = true;
    this.joints.geometry.attributes.position.array.set(p.subarray(base, base + this.nodes * 3));
    this.joints.geometry.attributes.position.needsUpdate = true;
    if (this.com) {
      const [x, y, z] = this.com.subarray(f * 3, f * 3 + 3);
      this.comBall.position.set(x, y, z);
      this.comDrop.geometry.attributes.position.array.set([x, y, z, x, 0, z]);
      this.comDrop.geometry.attributes.position.needsUpdate = true;
      this.comDrop.computeLineDistances();
      const pts = [];
      for (let k = 0; k < this.nFeet; k++) {
        const at = (f * this.nFeet + k) * 3;
        if (this.contact[f * this.nFeet + k] > 0.5) pts.push([this.feet[at], this.feet[at + 2]]);
      }
      const hull = convexHull(pts);
      const arr = this.bosLoop.geometry.attributes.position.array;
      hull.forEach(([x, z], k) => { arr[k * 3] = x; arr[k * 3 + 1] = 0.002; arr[k * 3 + 2] = z; });
      this.bosLoop.geometry.setDrawRange(0, hull.length);
      this.bosLoop.geometry.attributes.position.needsUpdate = true;
    }
  }

  // The body at one frame (the camera frames a person, not the whole path of a walk).
  bounds(frame = 0) {
    const box = new THREE.Box3();
    const v = new THREE.Vector3();
    for (let j = 0; j < this.nodes; j++) {
      const at = (frame * this.nodes + j) * 3;
      box.expandByPoint(v.set(this.pos[at], this.pos[at + 1], this.pos[at + 2]));
    }
    return box;
  }

  // Horizontal root position at a frame: the camera follows it.
  root(frame) {
    const at = Math.max(0, Math.min(this.n - 1, frame)) * this.nodes * 3;
    return new THREE.Vector3(this.pos[at], 0, this.pos[at + 2]);
  }
}

export class Player {
  // canvas: the <canvas>; onFrame(frame, time) is called whenever the shown frame changes.
  constructor(canvas, { onFrame = () => {} } = {}) {
    this.canvas = canvas;
    this.onFrame = onFrame;
    this.renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
    this.renderer.setPixelRatio(window.devicePixelRatio || 1);
    this.renderer.setClearColor(0x1c232b);
    this.scene = new THREE.Scene();
    this.camera = new THREE.PerspectiveCamera(45, 1, 0.01, 200);
    this.controls = new OrbitControls(this.camera, canvas);
    this.grid = floorGrid(20, 0.5);
    this.scene.add(this.grid);
    this.skeletons = [];
    this.time = 0;
    this.speed = 1;
    this.playing = false;
    this.frame = -1;
    this.followed = null;
    this.last = null;
    this.balance = false;
    this.resize();
    new ResizeObserver(() => this.resize()).observe(canvas);
    requestAnimationFrame((t) => this.tick(t));
  }

  add(track) {
    const s = new Skeleton(this.scene, track, COLORS[this.skeletons.length % COLORS.length]);
    s.setBalance(this.balance);
    this.skeletons.push(s);
    if (this.skeletons.length === 1) this.frameCamera(s.bounds(Math.max(0, this.frame)));
    this.show(Math.max(0, this.frame));
    return s;
  }

  get fps() { return this.skeletons.length ? this.skeletons[0].track.header.fps : 120; }
  get nFrames() { return Math.max(0, ...this.skeletons.map((s) => s.n)); }
  get duration() { return Math.max(0, this.nFrames - 1) / this.fps; }

  frameCamera(box) {
    const c = box.getCenter(new THREE.Vector3());
    const size = Math.max(box.getSize(new THREE.Vector3()).length(), 1.0);
    this.controls.target.copy(c);
    this.camera.position.set(c.x + size * 0.8, c.y + size * 0.35, c.z + size * 1.0);
    this.camera.near = size / 200;
    this.camera.far = size * 50;
    this.camera.updateProjectionMatrix();
    this.grid.position.set(Math.round(c.x * 2) / 2, 0, Math.round(c.z * 2) / 2);  // on its 0.5 m cells
    this.followed = null;
    this.controls.update();
  }

  resize() {
    const w = this.canvas.clientWidth || 640;
    const h = this.canvas.clientHeight || 400;
    this.renderer.setSize(w, h, false);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
  }

  setBalance(on) {
    this.balance = on;
    for (const s of this.skeletons) s.setBalance(on);
  }

  seek(time) {
    this.time = Math.max(0, Math.min(this.duration, time));
    this.show(Math.round(this.time * this.fps));
  }

  show(frame) {
    for (const s of this.skeletons) s.show(frame);
    if (this.skeletons.length) {
      // follow the first skeleton's root along the floor, keeping the user's view angle
      const r = this.skeletons[0].root(frame);
      if (this.followed) {
        const d = r.clone().sub(this.followed);
        this.camera.position.add(d);
        this.controls.target.add(d);
        this.grid.position.add(d).set(Math.round(this.grid.position.x * 2) / 2, 0,
          Math.round(this.grid.position.z * 2) / 2);
      }
      this.followed = r;
    }
    if (frame !== this.frame) {
      this.frame = frame;
      this.onFrame(frame, frame / this.fps);
    }
  }

  tick(now) {
    if (this.playing && this.last !== null && this.duration > 0) {
      this.time += ((now - this.last) / 1000) * this.speed;
      if (this.time > this.duration) this.time %= this.duration;
      this.show(Math.round(this.time * this.fps));
    }
    this.last = now;
    this.controls.update();
    this.renderer.render(this.scene, this.camera);
    requestAnimationFrame((t) => this.tick(t));
  }
}

// Play/pause, scrub, speed and balance controls bound to a player.
export function bindControls(player, ids) {
  const play = document.getElementById(ids.play);
  const scrub = document.getElementById(ids.scrub);
  const speed = document.getElementById(ids.speed);
  const balance = ids.balance ? document.getElementById(ids.balance) : null;
  const clock = ids.clock ? document.getElementById(ids.clock) : null;
  play.addEventListener("click", () => {
    player.playing = !player.playing;
    play.textContent = player.playing ? "pause" : "play";
  });
  scrub.addEventListener("input", () => player.seek(Number(scrub.value) / 1000 * player.duration));
  speed.addEventListener("change", () => { player.speed = Number(speed.value); });
  if (balance) balance.addEventListener("change", () => player.setBalance(balance.checked));
  return (frame, time) => {
    if (player.duration > 0 && document.activeElement !== scrub) {
      scrub.value = String(Math.round((time / player.duration) * 1000));
    }
    if (clock) clock.textContent = `${time.toFixed(2)} s · frame ${frame + 1}/${player.nFrames}`;
  };
}

export function webglAvailable() {
  try {
    const c = document.createElement("canvas");
    return !!(c.getContext("webgl2") || c.getContext("webgl"));
  } catch {
    return false;
  }
}
