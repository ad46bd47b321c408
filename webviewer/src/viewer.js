// The flight viewer of swarm-cover-env: one self-contained HTML page per flight file.
//
// swarm_cover_env/viewer.py writes the page: this bundle, the page's markup and the flights as
// JSON in <script id="flight-data">. Nothing is fetched: the page works offline, from file://.
// Layout of the data (format "swarm-cover-flight", version 1) is documented in viewer.py.
import {
  AmbientLight,
  BackSide,
  BufferAttribute,
  BufferGeometry,
  CircleGeometry,
  Color,
  DirectionalLight,
  DoubleSide,
  DynamicDrawUsage,
  EdgesGeometry,
  Float32BufferAttribute,
  Group,
  InstancedMesh,
  LineBasicMaterial,
  LineDashedMaterial,
  LineLoop,
  LineSegments,
  Matrix4,
  MOUSE,
  Mesh,
  MeshBasicMaterial,
  MeshLambertMaterial,
  Object3D,
  OrthographicCamera,
  PerspectiveCamera,
  Points,
  PointsMaterial,
  Quaternion,
  RingGeometry,
  Scene,
  Shape,
  ShapeGeometry,
  SphereGeometry,
  TOUCH,
  Vector3,
  WebGLRenderer,
} from "three";
import { OrbitControls } from "three/examples/jsm/controls/OrbitControls.js";

const FORMAT = "swarm-cover-flight";
const VERSION = 1;
const DEPARTED_COLOR = "#9e9e9e";
const FAULTY_COLOR = "#000000";
const DETECTED_COLOR = "#ffb300";
const ZONE_COLOR = "#2e7d32";

function decode(b64, Type) {
  const text = atob(b64);
  const bytes = new Uint8Array(text.length);
  for (let i = 0; i < text.length; i += 1) bytes[i] = text.charCodeAt(i);
  return new Type(bytes.buffer);
}

function element(tag, attrs = {}, children = []) {
  const node = document.createElement(tag);
  for (const [key, value] of Object.entries(attrs)) {
    if (key === "text") node.textContent = value;
    else node.setAttribute(key, value);
  }
  for (const child of children) node.appendChild(child);
  return node;
}

// One flight's arrays, decoded once.
function unpack(raw) {
  const F = raw.n_frames;
  const N = raw.n_agents;
  const flight = {
    title: raw.title,
    dim: raw.dim,
    F,
    N,
    times: raw.times,
    rates: raw.rates,
    positions: decode(raw.positions, Float32Array),
    roles: decode(raw.roles, Uint8Array),
    alive: decode(raw.alive, Uint8Array),
    detected: decode(raw.detected, Uint8Array),
    faulty: new Set(raw.faulty),
    roleNames: raw.role_names,
    roleColors: raw.role_colors.map((c) => new Color(c)),
    radius: raw.radius,
    targets: decode(raw.targets, Float32Array),
    zone: raw.zone && {
      outline: raw.zone.outline ? decode(raw.zone.outline, Float32Array) : null,
      margin: raw.zone.margin ? decode(raw.zone.margin, Float32Array) : null,
      vertices: raw.zone.vertices ? decode(raw.zone.vertices, Float32Array) : null,
      faces: raw.zone.faces ? decode(raw.zone.faces, Int32Array) : null,
    },
    edges: raw.edges.map((e) => ({ frame: e.frame, pairs: decode(e.pairs, Int32Array) })),
  };
  if (flight.positions.length !== F * N * 3) throw new Error(`${raw.title}: positions do not hold F x N x 3 values`);
  return flight;
}

function bounds(flight) {
  const lo = [Infinity, Infinity, Infinity];
  const hi = [-Infinity, -Infinity, -Infinity];
  const grow = (array) => {
    for (let i = 0; i < array.length; i += 3) {
      for (let d = 0; d < 3; d += 1) {
        lo[d] = Math.min(lo[d], array[i + d]);
        hi[d] = Math.max(hi[d], array[i + d]);
      }
    }
  };
  grow(flight.positions);
  grow(flight.targets);
  return { lo, hi, center: lo.map((v, d) => (v + hi[d]) / 2), size: Math.max(...hi.map((v, d) => v - lo[d]), 1) };
}

class FlightView {
  constructor(flight, canvasHost) {
    this.flight = flight;
    this.frameIndex = 0;
    this.scene = new Scene();
    this.scene.background = new Color("#ffffff");
    this.box = bounds(flight);
    const { center, size } = this.box;
    const planar = flight.dim === 2;
    const width = canvasHost.clientWidth || 800;
    const height = canvasHost.clientHeight || 600;
    if (planar) {
      const half = size * 0.6;
      const aspect = width / height;
      this.camera = new OrthographicCamera(-half * aspect, half * aspect, half, -half, -10 * size, 10 * size);
      this.camera.position.set(center[0], center[1], size);
    } else {
      this.camera = new PerspectiveCamera(45, width / height, size * 0.01, size * 20);
      this.camera.up.set(0, 0, 1);
      this.camera.position.set(center[0] + 0.95 * size, center[1] - 0.95 * size, center[2] + 0.65 * size);
      this.scene.add(new AmbientLight(0xffffff, 2.0));
      const sun = new DirectionalLight(0xffffff, 1.5);
      sun.position.set(1, -1, 2);
      this.scene.add(sun);
    }
    this.layers = {
      zone: new Group(),
      targets: new Group(),
      edges: new Group(),
      agents: new Group(),
      markers: new Group(),
    };
    for (const layer of Object.values(this.layers)) this.scene.add(layer);
    this.buildZone();
    this.buildTargets();
    this.buildEdges();
    this.buildAgents();
  }

  buildZone() {
    const { zone, dim } = this.flight;
    if (!zone) return;
    const fill = new MeshBasicMaterial({
      color: ZONE_COLOR,
      transparent: true,
      opacity: dim === 2 ? 0.22 : 0.16,
      side: DoubleSide,
      depthWrite: false,
    });
    const line = new LineBasicMaterial({ color: ZONE_COLOR, transparent: true, opacity: 0.8 });
    if (dim === 2) {
      const v = zone.outline;
      const shape = new Shape();
      shape.moveTo(v[0], v[1]);
      for (let i = 3; i < v.length; i += 3) shape.lineTo(v[i], v[i + 1]);
      const mesh = new Mesh(new ShapeGeometry(shape), fill);
      mesh.position.z = -0.02 * this.box.size;
      this.layers.zone.add(mesh);
      const outline = new BufferGeometry();
      outline.setAttribute("position", new Float32BufferAttribute(v, 3));
      this.layers.zone.add(new LineLoop(outline, line));
      const margin = new BufferGeometry();
      margin.setAttribute("position", new Float32BufferAttribute(zone.margin, 3));
      const dashed = new LineLoop(margin, new LineDashedMaterial({ color: ZONE_COLOR, dashSize: this.box.size / 80, gapSize: this.box.size / 120 }));
      dashed.computeLineDistances();
      this.layers.zone.add(dashed);
    } else {
      const v = zone.vertices;
      const geometry = new BufferGeometry();
      geometry.setAttribute("position", new Float32BufferAttribute(v, 3));
      geometry.setIndex(new BufferAttribute(new Uint32Array(zone.faces), 1));
      this.layers.zone.add(new Mesh(geometry, fill));
      this.layers.zone.add(new LineSegments(new EdgesGeometry(geometry, 1), line));
    }
  }

  buildTargets() {
    const geometry = new BufferGeometry();
    geometry.setAttribute("position", new Float32BufferAttribute(this.flight.targets, 3));
    const material = new PointsMaterial({ color: ZONE_COLOR, size: 2, sizeAttenuation: false, transparent: true, opacity: 0.45 });
    this.layers.targets.add(new Points(geometry, material));
  }

  buildEdges() {
    this.edgeGeometry = new BufferGeometry();
    const most = Math.max(1, ...this.flight.edges.map((e) => e.pairs.length));
    this.edgePositions = new Float32Array(most * 3);
    const attribute = new BufferAttribute(this.edgePositions, 3);
    attribute.setUsage(DynamicDrawUsage);
    this.edgeGeometry.setAttribute("position", attribute);
    const material = new LineBasicMaterial({ color: "#424242", transparent: true, opacity: 0.35 });
    this.layers.edges.add(new LineSegments(this.edgeGeometry, material));
  }

  buildAgents() {
    const { N, radius, dim } = this.flight;
    const body = dim === 2 ? new CircleGeometry(radius, 24) : new SphereGeometry(radius, 18, 12);
    const material = dim === 2 ? new MeshBasicMaterial() : new MeshLambertMaterial();
    this.agents = new InstancedMesh(body, material, N);
    this.agents.instanceMatrix.setUsage(DynamicDrawUsage);
    this.outline = new InstancedMesh(
      dim === 2 ? new CircleGeometry(radius * 1.25, 24) : new SphereGeometry(radius * 1.18, 18, 12),
      new MeshBasicMaterial({ color: "#212121", side: dim === 2 ? DoubleSide : BackSide }),
      N,
    );
    this.outline.instanceMatrix.setUsage(DynamicDrawUsage);
    if (dim === 2) this.outline.position.z = -0.005 * this.box.size;
    this.layers.agents.add(this.outline, this.agents);
    const ring = (inner, outer, color) => {
      const mesh = new InstancedMesh(
        new RingGeometry(radius * inner, radius * outer, 32),
        new MeshBasicMaterial({ color, side: DoubleSide, depthTest: dim === 2 }),
        N,
      );
      mesh.instanceMatrix.setUsage(DynamicDrawUsage);
      mesh.count = 0;
      mesh.renderOrder = 2;
      this.layers.markers.add(mesh);
      return mesh;
    };
    this.faultyRing = ring(1.6, 2.1, FAULTY_COLOR);
    this.detectedRing = ring(2.3, 2.9, DETECTED_COLOR);
    this.holder = new Object3D();
    this.scratch = new Matrix4();
  }

  position(frame, agent, out) {
    const k = (frame * this.flight.N + agent) * 3;
    const p = this.flight.positions;
    return out.set(p[k], p[k + 1], p[k + 2]);
  }

  setFrame(frame) {
    const f = this.flight;
    const k = Math.max(0, Math.min(f.F - 1, Math.round(frame)));
    this.frameIndex = k;
    const here = new Vector3();
    const color = new Color();
    const departed = new Color(DEPARTED_COLOR);
    for (let i = 0; i < f.N; i += 1) {
      this.position(k, i, here);
      const alive = f.alive[k * f.N + i] === 1;
      this.holder.position.copy(here);
      this.holder.scale.setScalar(alive ? 1 : 0.8);
      this.holder.quaternion.identity();
      this.holder.updateMatrix();
      this.agents.setMatrixAt(i, this.holder.matrix);
      this.outline.setMatrixAt(i, this.holder.matrix);
      color.copy(alive ? f.roleColors[f.roles[k * f.N + i]] : departed);
      this.agents.setColorAt(i, color);
    }
    this.agents.instanceMatrix.needsUpdate = true;
    this.outline.instanceMatrix.needsUpdate = true;
    if (this.agents.instanceColor) this.agents.instanceColor.needsUpdate = true;
    this.placeMarkers();
    this.placeEdges(k);
    this.agents.computeBoundingSphere();
    this.outline.computeBoundingSphere();
  }

  placeMarkers() {
    const f = this.flight;
    const k = this.frameIndex;
    const turn = this.camera.quaternion;
    const here = new Vector3();
    let faulty = 0;
    let detected = 0;
    for (let i = 0; i < f.N; i += 1) {
      this.position(k, i, here);
      this.holder.position.copy(here);
      this.holder.quaternion.copy(f.dim === 2 ? new Quaternion() : turn);
      this.holder.scale.setScalar(1);
      this.holder.updateMatrix();
      if (f.faulty.has(i)) this.faultyRing.setMatrixAt(faulty++, this.holder.matrix);
      if (f.detected[k * f.N + i] === 1) this.detectedRing.setMatrixAt(detected++, this.holder.matrix);
    }
    for (const [mesh, count] of [[this.faultyRing, faulty], [this.detectedRing, detected]]) {
      mesh.count = count;
      mesh.instanceMatrix.needsUpdate = true;
      mesh.computeBoundingSphere();
    }
  }

  placeEdges(k) {
    const f = this.flight;
    let version = null;
    for (const e of f.edges) if (e.frame <= k) version = e;
    const out = this.edgePositions;
    const pairs = version ? version.pairs : new Int32Array(0);
    for (let j = 0; j < pairs.length; j += 1) {
      const src = (k * f.N + pairs[j]) * 3;
      out[3 * j] = f.positions[src];
      out[3 * j + 1] = f.positions[src + 1];
      out[3 * j + 2] = f.positions[src + 2];
    }
    this.edgeGeometry.setDrawRange(0, pairs.length);
    this.edgeGeometry.attributes.position.needsUpdate = true;
    this.edgeGeometry.computeBoundingSphere();
  }

  counts(k) {
    const f = this.flight;
    const roles = f.roleNames.map(() => 0);
    let departed = 0;
    let detected = 0;
    for (let i = 0; i < f.N; i += 1) {
      if (f.alive[k * f.N + i] !== 1) departed += 1;
      else roles[f.roles[k * f.N + i]] += 1;
      if (f.detected[k * f.N + i] === 1) detected += 1;
    }
    return { roles, departed, detected, faulty: f.faulty.size };
  }
}

function legendRow(color, label, shape) {
  const swatch = element("span", { class: `swatch ${shape}` });
  swatch.style.setProperty("--c", color);
  return element("div", { class: "legend-row" }, [swatch, element("span", { text: label })]);
}

function main() {
  const source = document.getElementById("flight-data");
  const data = JSON.parse(source.textContent);
  if (data.format !== FORMAT || data.version !== VERSION) {
    throw new Error(`not a ${FORMAT} v${VERSION} file (got ${data.format} v${data.version})`);
  }
  const flights = data.flights.map(unpack);
  const host = document.getElementById("view");
  const ui = {
    title: document.getElementById("title"),
    clock: document.getElementById("clock"),
    slider: document.getElementById("slider"),
    play: document.getElementById("play"),
    speed: document.getElementById("speed"),
    legend: document.getElementById("legend"),
    choose: document.getElementById("flight"),
    toggles: {
      edges: document.getElementById("show-edges"),
      zone: document.getElementById("show-zone"),
      targets: document.getElementById("show-targets"),
    },
  };
  let renderer;
  try {
    renderer = new WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
  } catch (error) {
    host.textContent = `This browser gives no WebGL context: ${error.message}`;
    document.body.dataset.ready = "error";
    return;
  }
  renderer.setPixelRatio(window.devicePixelRatio || 1);
  // the canvas fills its box (CSS); the drawing buffer follows the box's size
  renderer.setSize(host.clientWidth || 800, host.clientHeight || 600, false);
  host.appendChild(renderer.domElement);

  let view = null;
  let controls = null;
  let playing = false;
  let last = null;
  let cursor = 0;

  const legend = () => {
    const f = view.flight;
    const c = view.counts(view.frameIndex);
    ui.legend.replaceChildren(
      ...f.roleNames.map((name, r) => legendRow(`#${f.roleColors[r].getHexString()}`, `${name} (${c.roles[r]})`, "dot")),
      legendRow(DEPARTED_COLOR, `departed (${c.departed})`, "dot"),
      legendRow(FAULTY_COLOR, `faulty, ground truth (${c.faulty})`, "ring"),
      legendRow(DETECTED_COLOR, `detected online (${c.detected})`, "ring"),
      legendRow(ZONE_COLOR, f.dim === 2 ? "target zone (dashed: + margin)" : "target zone (hull of D)", "area"),
    );
  };
  const show = (frame) => {
    view.setFrame(frame);
    cursor = view.frameIndex;
    ui.slider.value = String(view.frameIndex);
    const f = view.flight;
    const t = f.times[view.frameIndex];
    const rate = f.rates ? `, converged ${(100 * f.rates[view.frameIndex]).toFixed(1)} %` : "";
    ui.clock.textContent = `t = ${t.toFixed(1)} s${rate} (frame ${view.frameIndex + 1}/${f.F})`;
    legend();
  };
  const choose = (index) => {
    if (controls) controls.dispose();
    view = new FlightView(flights[index], host);
    controls = new OrbitControls(view.camera, renderer.domElement);
    controls.target.set(...view.box.center);
    if (view.flight.dim === 2) {
      controls.enableRotate = false;
      controls.screenSpacePanning = true;
      controls.mouseButtons = { LEFT: MOUSE.PAN, MIDDLE: MOUSE.DOLLY, RIGHT: MOUSE.PAN };
      controls.touches = { ONE: TOUCH.PAN, TWO: TOUCH.DOLLY_PAN };
    }
    controls.update();
    for (const [name, box] of Object.entries(ui.toggles)) view.layers[name].visible = box.checked;
    ui.title.textContent = view.flight.title;
    ui.slider.max = String(view.flight.F - 1);
    show(0);
  };
  if (flights.length > 1) {
    ui.choose.replaceChildren(...flights.map((f, i) => element("option", { value: String(i), text: f.title })));
    ui.choose.hidden = false;
    ui.choose.addEventListener("change", () => choose(Number(ui.choose.value)));
  }
  for (const [name, box] of Object.entries(ui.toggles)) {
    box.addEventListener("change", () => {
      view.layers[name].visible = box.checked;
    });
  }
  ui.slider.addEventListener("input", () => {
    playing = false;
    ui.play.textContent = "play";
    show(Number(ui.slider.value));
  });
  ui.play.addEventListener("click", () => {
    playing = !playing;
    if (playing && view.frameIndex >= view.flight.F - 1) show(0);
    ui.play.textContent = playing ? "pause" : "play";
    last = null;
  });
  const fit = () => {
    const w = host.clientWidth;
    const h = host.clientHeight;
    if (!w || !h || !view) return;
    renderer.setSize(w, h, false);
    const cam = view.camera;
    if (cam.isPerspectiveCamera) cam.aspect = w / h;
    else {
      const half = (cam.top - cam.bottom) / 2;
      cam.left = (-half * w) / h;
      cam.right = (half * w) / h;
    }
    cam.updateProjectionMatrix();
  };
  new ResizeObserver(fit).observe(host);
  const tick = (now) => {
    if (playing) {
      const f = view.flight;
      if (last !== null) {
        // the clock follows mission time: `speed` mission seconds per second
        const span = f.F > 1 ? (f.times[f.F - 1] - f.times[0]) / (f.F - 1) : 1;
        cursor += ((now - last) / 1000) * Number(ui.speed.value) / span;
        if (cursor >= f.F - 1) {
          cursor = f.F - 1;
          playing = false;
          ui.play.textContent = "play";
        }
        const next = Math.floor(cursor);
        if (next !== view.frameIndex) {
          const keep = cursor;
          show(next);
          cursor = keep;
        }
      }
      last = now;
    }
    controls.update();
    if (view.flight.dim === 3) view.placeMarkers();
    renderer.render(view.scene, view.camera);
    requestAnimationFrame(tick);
  };
  choose(0);
  renderer.render(view.scene, view.camera);
  requestAnimationFrame(tick);

  // what the tests (and a curious user's console) read
  window.swarmViewer = {
    flights: flights.length,
    choose: (i) => {
      ui.choose.value = String(i);
      choose(i);
    },
    frames: () => view.flight.F,
    frame: () => view.frameIndex,
    setFrame: (k) => {
      playing = false;
      show(k);
      renderer.render(view.scene, view.camera);
    },
    project: (agent) => {
      const p = view.position(view.frameIndex, agent, new Vector3()).project(view.camera);
      const r = renderer.domElement.getBoundingClientRect();
      return [r.left + ((p.x + 1) / 2) * r.width, r.top + ((1 - p.y) / 2) * r.height];
    },
    counts: () => view.counts(view.frameIndex),
  };
  document.body.dataset.ready = "1";
}

try {
  main();
} catch (error) {
  document.body.dataset.ready = "error";
  const box = document.getElementById("view");
  if (box) box.textContent = `The flight viewer failed: ${error.message}`;
  throw error;
}
