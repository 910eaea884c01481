// defo-train serve: the page. Plain JavaScript and WebGL2; the SDFs come from /sdf in the wire
// format of docs/FORMATS.md (64-byte header, one byte per node, x fastest, time slowest).
'use strict';

const Q = new URLSearchParams(location.search);
const CLIENT = Math.random().toString(36).slice(2, 10);
const SHOT = Q.has('shot');
const $ = (id) => document.getElementById(id);

// ---------------------------------------------------------------- reports to the server
function report(obj) {
  const body = JSON.stringify(obj);
  return fetch('/report', { method: 'POST', body }).catch(() => {});
}
window.addEventListener('error', (e) => report({ kind: 'error', message: String(e.message) }));
window.addEventListener('unhandledrejection', (e) => report({ kind: 'error', message: String(e.reason) }));
const consoleError = console.error.bind(console);
console.error = (...a) => { report({ kind: 'error', message: a.map(String).join(' ') }); consoleError(...a); };

// ---------------------------------------------------------------- wire format
function decodeSdf(buf) {
  const v = new DataView(buf);
  const magic = String.fromCharCode(v.getUint8(0), v.getUint8(1), v.getUint8(2), v.getUint8(3));
  if (magic !== 'LQSD') throw new Error('not an SDF message');
  const u = (o) => v.getUint32(o, true);
  const f = (o) => v.getFloat32(o, true);
  const h = {
    version: u(4), space: u(8),
    dims: [u(12), u(16), u(20), u(24)],
    origin: [f(28), f(32), f(36), f(40)],
    spacing: [f(44), f(48), f(52), f(56)],
    band: f(60),
  };
  const slice = h.dims[0] * h.dims[1] * h.dims[2];
  const bytes = new Uint8Array(buf, 64);
  if (bytes.length !== slice * h.dims[3]) throw new Error('truncated SDF message');
  return { h, bytes, slice, serial: ++decodeSdf.serial };
}
decodeSdf.serial = 0;

async function fetchField(url) {
  const r = await fetch(url);
  if (r.status === 409) return null; // superseded: a newer request of ours is queued
  if (!r.ok) throw new Error(url + ': ' + r.status + ' ' + (await r.text()).trim());
  const ms = parseFloat(r.headers.get('X-Generate-Ms') || 'NaN');
  const field = decodeSdf(await r.arrayBuffer());
  field.generateMs = ms;
  field.key = (url.match(/alpha=([^&]*)/) || [])[1];
  return field;
}

// ---------------------------------------------------------------- state
const S = {
  info: null, alpha: [], t: 0, playing: !SHOT, speed: 1, overlay: 'none',
  yaw: 0.6, pitch: 0.45, dist: 2.2, target: [0, 0, 0], extent: 1,
  gen: null, ref: null, refKey: null, dirty: true,
};

function phys(i, a) {
  const p = S.info.parameters && S.info.parameters.params[i];
  return p ? p.at_0 + a * (p.at_1 - p.at_0) : null;
}
function paramName(i) {
  const p = S.info.parameters && S.info.parameters.params[i];
  return p ? p.name : 'α' + (i + 1);
}
function matchingSample() {
  return S.info.samples.find((s) => s.alpha.every((a, i) => Math.abs(a - S.alpha[i]) < 1e-6));
}

// ---------------------------------------------------------------- UI
// a parameter's doc and unit, where a built-in scene names it ("drop radius (m)" → m)
function paramDoc(i) { return (S.info.param_docs || [])[i] || null; }
function paramUnit(i) {
  const d = paramDoc(i), m = d && d.match(/\(([^;)]*)/);
  return m ? m[1].trim() : '';
}

function buildUI() {
  const info = S.info;
  const timed = info.dims[3] > 1;
  $('modelname').textContent = info.model + ' · ' + info.space + 'D' +
    (timed ? ' + time (' + info.dims[3] + ' nodes)' : '') + ' · ' +
    info.dims.slice(0, info.space).join('×') + ' nodes';
  $('what').textContent = (timed ? 'The liquid surface over time' : 'The liquid') +
    ' generated for the parameters below: ψ0, one simulation\'s SDF, deformed by the weighted ' +
    'deformations and the generated refinement (paper A).';
  const box = $('params');
  for (let i = 0; i < info.n_params; i++) {
    const a0 = Q.has('alpha') ? parseFloat(Q.get('alpha').split(',')[i]) : 0.5;
    S.alpha.push(Number.isFinite(a0) ? Math.min(1, Math.max(0, a0)) : 0.5);
    const div = document.createElement('div');
    div.className = 'ctl';
    const doc = paramDoc(i);
    div.innerHTML = '<label' + (doc ? ' title="' + doc.replace(/"/g, '&quot;') + '"' : '') + '><span>' + paramName(i) +
      '</span><span class="val" id="pv' + i + '"></span></label>' +
      '<div class="row"><input type="range" min="0" max="1" step="any" id="p' + i + '" aria-label="' + paramName(i) + ' (α)">' +
      '<input type="number" min="0" max="1" step="0.001" id="n' + i + '" title="α: type an exact value in [0, 1]"></div>' +
      (doc ? '<div class="doc">' + doc + '</div>' : '');
    box.appendChild(div);
    const el = div.querySelector('input[type=range]'), num = div.querySelector('input[type=number]');
    el.value = S.alpha[i];
    const set = (v) => {
      S.alpha[i] = v;
      inputs.push([performance.now(), alphaKey(S.alpha)]);
      paramsChanged();
    };
    el.addEventListener('input', () => set(parseFloat(el.value)));
    num.addEventListener('change', () => {
      const v = parseFloat(num.value);
      if (!Number.isFinite(v)) { showParams(); return; }
      el.value = Math.min(1, Math.max(0, v));
      set(parseFloat(el.value));
    });
  }
  const T = info.dims[3];
  if (T <= 1) $('timectl').style.display = 'none';
  const tEl = $('time');
  tEl.max = T - 1;
  if (Q.has('t')) S.t = Math.min(T - 1, Math.max(0, parseFloat(Q.get('t')) || 0));
  tEl.addEventListener('input', () => { S.t = parseFloat(tEl.value); S.dirty = true; });
  $('play').addEventListener('click', () => { S.playing = !S.playing; $('play').textContent = S.playing ? 'pause' : 'play'; });
  $('play').textContent = S.playing ? 'pause' : 'play';
  $('speed').addEventListener('change', () => { S.speed = parseFloat($('speed').value); });
  const ov = $('overlay');
  if (Q.has('overlay')) { S.overlay = Q.get('overlay'); ov.value = S.overlay; }
  ov.addEventListener('change', () => { S.overlay = ov.value; overlayChanged(); });
  const sel = $('samples');
  for (const s of info.samples) {
    const o = document.createElement('option');
    o.value = s.index;
    o.textContent = s.name.replace(/\.npz$/, '') + ' · ' + (s.set === 'validation' ? 'held out' : 'train');
    o.title = 'α = ' + s.alpha.map((a) => a.toFixed(3)).join(', ');
    sel.appendChild(o);
  }
  sel.addEventListener('change', () => {
    if (sel.value === '') return;
    const s = info.samples[+sel.value];
    s.alpha.forEach((a, i) => { S.alpha[i] = a; $('p' + i).value = a; });
    paramsChanged();
  });
  // the legend: only what this model's view can show
  $('legend').innerHTML = [
    ['#4d94eb', timed || info.space === 3 ? 'generated surface' : 'generated liquid (its contour white)'],
    ['#f28c33', 'overlay: the simulation at this α (a training or held-out sample)'],
    ['#bfbfbf', 'overlay: ψ0, the undeformed input'],
    ['#bfccd9', tankBox() ? 'lines: the tank' + (info.parameters && info.parameters.obstacles.length ? ' and its obstacles' : '')
      : info.space === 3 ? "lines: the grid's box" : null],
  ].filter(([, t]) => t).map(([c, t]) => '<div><span class="sw" style="background:' + c + '"></span>' + t + '</div>').join('');
  $('hint').textContent = info.space === 3 ? 'view: drag to orbit · wheel to zoom · double-click to reset' : '';
  showParams();
}

function showParams() {
  for (let i = 0; i < S.alpha.length; i++) {
    const p = phys(i, S.alpha[i]), u = paramUnit(i);
    $('pv' + i).textContent = p === null ? '' : p.toPrecision(3) + (u ? ' ' + u : '');
    const num = $('n' + i);
    if (document.activeElement !== num) num.value = S.alpha[i].toFixed(3);
  }
  const s = matchingSample();
  $('samplenote').textContent = s ? 'this α is ' + (s.set === 'validation' ? 'held-out' : 'training') + ' sample ' + s.name.replace(/\.npz$/, '') : '';
}

function paramsChanged() {
  showParams();
  requestGenerate();
  overlayChanged();
}

async function overlayChanged() {
  let key = null;
  const note = $('overlaynote');
  note.textContent = '';
  if (S.overlay === 'psi0') key = '/psi0';
  if (S.overlay === 'reference') {
    const s = matchingSample();
    if (s) key = '/sample?index=' + s.index;
    else note.textContent = 'no training or held-out sample at this α (pick one below)';
  }
  if (key === S.refKey) { S.dirty = true; return; }
  S.refKey = key;
  S.ref = null;
  S.dirty = true;
  if (key) {
    const f = await fetchField(key);
    if (S.refKey === key) { S.ref = f; S.dirty = true; }
  }
}

// A new α, and the drag: exactly one generation request in flight, always for the newest α.
// Every answer is drawn at once, even when the slider has moved on meanwhile (it is the latest
// finished picture), and the request for the slider's α now leaves before that draw, so the
// server generates while the page draws: a dragged slider updates the surface continuously.
// Space-time models are asked for the time node on screen (/slice: v_fin, the networks and that
// node only); the whole space-time SDF (for playback) only once the slider rests at the α just
// drawn. The server answers our stale queued requests 409; playback pauses while a request is
// out (it would compete for the cores the server generates on).
let inFlight = false, busy = 0;
const alphaKey = (a) => a.map((x) => x.toFixed(6)).join(',');
// for the drag benchmark: the slider's input events [time, α key], the pictures presented
// [time, α key, whether the slider had moved on], each request's time to its picture (ms)
const presented = [], inputs = [], requestTimes = [];
async function requestGenerate() {
  if (inFlight) return; // the answer in flight sends the next request for the newest α
  inFlight = true;
  try {
    let next = request(S.alpha.slice());
    while (next) {
      const r = await next;
      // the slider moved while this was generated: ask for where it is now, then draw
      next = alphaKey(S.alpha) !== r.key ? request(S.alpha.slice()) : null;
      if (r.field) show(r.field, r.key, r.t0);
      if (!next && r.field) fetchWhole(r.key, r.t0);
    }
  } finally {
    inFlight = false;
  }
}

// the answer to one generation request for α: {key, t0, field} (field null when superseded);
// space-time models: the time node on screen
function request(alpha) {
  const key = alphaKey(alpha), t0 = performance.now();
  const T = S.info.dims[3];
  let url = (T <= 1 ? '/sdf' : '/slice') + '?alpha=' + key + '&client=' + CLIENT;
  if (T > 1) url += '&t=' + Math.min(T - 1, Math.round(S.t));
  busy++;
  return fetchField(url).then(
    (field) => { busy--; return { key, t0, field }; },
    (e) => { busy--; throw e; });
}

// the whole space-time grid of the α on screen, kept while it still is (the slider may move)
function fetchWhole(key, t0) {
  if (S.info.dims[3] <= 1) return Promise.resolve(S.gen);
  return fetchField('/sdf?alpha=' + key + '&client=' + CLIENT).then((f) => {
    if (!f || S.genKey !== key || alphaKey(S.alpha) !== key) return null;
    f.fetchMs = performance.now() - t0;
    S.gen = f;
    S.dirty = true;
    return f;
  });
}

function show(field, key, t0) {
  field.fetchMs = performance.now() - t0;
  S.gen = field;
  S.genKey = key;
  draw();
  sync();
  S.dirty = false;
  const now = performance.now();
  // [time, α key, whether the slider had already moved on: an answer the old page dropped]
  presented.push([now, key, alphaKey(S.alpha) !== key]);
  requestTimes.push(now - t0); // request to presented picture
}

// One α at a time (the benchmark's clicks): resolves when its answer is drawn ({first: the
// field, or null when superseded}); `full`: the whole space-time grid.
function generateOnce(alpha) {
  return request(alpha).then((r) => {
    if (!r.field) return { key: r.key, first: null, full: Promise.resolve(null) };
    show(r.field, r.key, r.t0);
    return { key: r.key, first: r.field, full: fetchWhole(r.key, r.t0) };
  });
}

// ---------------------------------------------------------------- WebGL2
let gl, progRay, progFlat, progLine, progMesh, quad, lineBuf, lineCount = 0;
const RENDER = Q.get('render') === 'ray' ? 'ray' : 'mesh';
const meshes = { gen: null, ref: null };
const netTimes = []; // surface-nets extraction times (ms), for the benchmark
const texUnits = {};

const VS_QUAD = `#version 300 es
in vec2 pos; out vec2 ndc;
void main() { ndc = pos; gl_Position = vec4(pos, 0.0, 1.0); }`;

const FIELD = `
uniform highp sampler3D g0, g1, r0, r1;
uniform float tf;
uniform vec3 boxMin, boxMax, texel;
vec3 tc(vec3 p) { return (p - boxMin) / (boxMax - boxMin) * (1.0 - texel) + 0.5 * texel; }
float gen(vec3 u) { return mix(texture(g0, u).r, texture(g1, u).r, tf) - 0.5; }
float ref(vec3 u) { return mix(texture(r0, u).r, texture(r1, u).r, tf) - 0.5; }
`;

// 3D: rays through the grid's box, first sign change of the generated (and overlay) field,
// bisection, normal from the field's gradient, simple shading; depth written for the lines.
const FS_RAY = `#version 300 es
precision highp float;
in vec2 ndc; out vec4 color;
uniform mat4 invVP, VP;
uniform int overlay;
uniform float stepLen, band;
` + FIELD + `
vec2 hitBox(vec3 o, vec3 d) {
  vec3 inv = 1.0 / d;
  vec3 a = (boxMin - o) * inv, b = (boxMax - o) * inv;
  vec3 lo = min(a, b), hi = max(a, b);
  return vec2(max(max(lo.x, lo.y), max(lo.z, 0.0)), min(min(hi.x, hi.y), hi.z));
}
// sphere tracing on the truncated SDF: a step of 0.8 φ (at most 0.8 of the band), at least
// half a cell, so empty space costs a few steps and no surface thinner than a cell is crossed
float march(vec3 o, vec3 d, vec2 span, bool isRef) {
  float prev = span.x, t = span.x;
  for (int i = 0; i < 1024; i++) {
    if (t > span.y) break;
    vec3 u = tc(o + t * d);
    float v = isRef ? ref(u) : gen(u);
    if (v >= 0.0) { prev = t; t += max(stepLen, 1.6 * band * v); continue; }
    {
      float a = prev, b = t;
      for (int k = 0; k < 6; k++) {
        float m = 0.5 * (a + b);
        vec3 um = tc(o + m * d);
        float vm = isRef ? ref(um) : gen(um);
        if (vm < 0.0) b = m; else a = m;
      }
      return b;
    }
  }
  return -1.0;
}
vec3 normalAt(vec3 u, bool isRef) {
  vec3 e = texel;
  vec3 g;
  if (isRef) g = vec3(ref(u + vec3(e.x, 0, 0)) - ref(u - vec3(e.x, 0, 0)),
                      ref(u + vec3(0, e.y, 0)) - ref(u - vec3(0, e.y, 0)),
                      ref(u + vec3(0, 0, e.z)) - ref(u - vec3(0, 0, e.z)));
  else g = vec3(gen(u + vec3(e.x, 0, 0)) - gen(u - vec3(e.x, 0, 0)),
                gen(u + vec3(0, e.y, 0)) - gen(u - vec3(0, e.y, 0)),
                gen(u + vec3(0, 0, e.z)) - gen(u - vec3(0, 0, e.z)));
  g /= (boxMax - boxMin) * e;
  return length(g) > 0.0 ? normalize(g) : vec3(0, 1, 0);
}
vec3 shade(vec3 n, vec3 d, vec3 base) {
  vec3 l = normalize(vec3(0.4, 1.0, 0.6));
  float diff = max(dot(n, l), 0.0);
  float spec = pow(max(dot(n, normalize(l - d)), 0.0), 48.0);
  float sky = 0.5 + 0.5 * n.y;
  return base * (0.25 + 0.2 * sky + 0.65 * diff) + vec3(0.35) * spec;
}
void main() {
  vec4 a = invVP * vec4(ndc, -1.0, 1.0), b = invVP * vec4(ndc, 1.0, 1.0);
  vec3 o = a.xyz / a.w, d = normalize(b.xyz / b.w - o);
  vec2 span = hitBox(o, d);
  if (span.x >= span.y) discard;
  float tg = march(o, d, span, false);
  float tr = overlay > 0 ? march(o, d, span, true) : -1.0;
  if (tg < 0.0 && tr < 0.0) discard;
  vec3 c = vec3(0.0);
  float alpha = 1.0, tHit = tg;
  if (tg >= 0.0) c = shade(normalAt(tc(o + tg * d), false), d, vec3(0.30, 0.58, 0.92));
  if (tr >= 0.0 && (tg < 0.0 || tr < tg - 0.5 * stepLen)) {
    vec3 cr = shade(normalAt(tc(o + tr * d), true), d, overlay == 1 ? vec3(0.95, 0.55, 0.2) : vec3(0.75));
    if (tg < 0.0) { c = cr; alpha = 0.55; } else c = mix(c, cr, 0.55);
    tHit = tr;
  }
  vec4 clip = VP * vec4(o + tHit * d, 1.0);
  gl_FragDepth = clamp(0.5 + 0.5 * clip.z / clip.w, 0.0, 1.0);
  color = vec4(c, alpha);
}`;

// 2D: the zero contour (and the inside) of the generated field, the overlay's contour.
const FS_FLAT = `#version 300 es
precision highp float;
in vec2 ndc; out vec4 color;
uniform mat4 invVP;
uniform int overlay;
` + FIELD + `
void main() {
  vec4 w = invVP * vec4(ndc, 0.0, 1.0);
  vec3 p = vec3(w.xy / w.w, 0.5 * (boxMin.z + boxMax.z));
  if (any(lessThan(p.xy, boxMin.xy)) || any(greaterThan(p.xy, boxMax.xy))) discard;
  vec3 u = tc(p);
  float v = gen(u);
  float fw = max(fwidth(v), 1e-4);
  vec3 c = v < 0.0 ? vec3(0.30, 0.58, 0.92) : vec3(0.16, 0.18, 0.21);
  c = mix(c, vec3(0.9, 0.95, 1.0), 1.0 - smoothstep(0.5, 1.5, abs(v) / fw));
  if (overlay > 0) {
    float r = ref(u);
    float fr = max(fwidth(r), 1e-4);
    vec3 oc = overlay == 1 ? vec3(0.95, 0.55, 0.2) : vec3(0.75);
    c = mix(c, oc, 1.0 - smoothstep(0.5, 1.5, abs(r) / fr));
  }
  color = vec4(c, 1.0);
}`;

const VS_LINE = `#version 300 es
in vec3 pos; uniform mat4 VP;
void main() { gl_Position = VP * vec4(pos, 1.0); }`;
const FS_LINE = `#version 300 es
precision highp float; out vec4 color; uniform vec4 tint;
void main() { color = tint; }`;

// 3D, the default: the zero set as a surface-nets mesh made here from the (time-blended) slice,
// normals from the field's gradient, the same shading as the ray marcher
const VS_MESH = `#version 300 es
in vec3 pos; in vec3 nrm; uniform mat4 VP; out vec3 n; out vec3 w;
void main() { n = nrm; w = pos; gl_Position = VP * vec4(pos, 1.0); }`;
const FS_MESH = `#version 300 es
precision highp float;
in vec3 n; in vec3 w; out vec4 color;
uniform vec3 eye, base; uniform float alpha; uniform int ortho; uniform vec3 viewDir;
void main() {
  vec3 d = ortho == 1 ? viewDir : normalize(w - eye);
  vec3 nn = normalize(n);
  if (dot(nn, d) > 0.0) nn = -nn;
  vec3 l = normalize(vec3(0.4, 1.0, 0.6));
  float diff = max(dot(nn, l), 0.0);
  float spec = pow(max(dot(nn, normalize(l - d)), 0.0), 48.0);
  float sky = 0.5 + 0.5 * nn.y;
  color = vec4(base * (0.25 + 0.2 * sky + 0.65 * diff) + vec3(0.35) * spec, alpha);
}`;

// Surface nets (one vertex per cell the zero set crosses, at the mean of its edge crossings;
// one quad per crossed grid edge) of slice k0 blended with k1 by tf. Positions in world units.
// The field is padded by one node of "outside", so liquid cut by the grid's box is closed there
// (as the ray marcher sees it).
const netScratch = {};
function surfaceNets(field, k0, k1, tf) {
  const [mx, my, mz] = field.h.dims, h = field.h.spacing;
  const o = field.h.origin.map((x, a) => x - h[a]);
  const [nx, ny, nz] = [mx + 2, my + 2, mz + 2];
  const n = nx * ny * nz, m = mx * my * mz;
  if (!netScratch.f || netScratch.f.length < n) {
    netScratch.f = new Float32Array(n);
    netScratch.vid = new Int32Array(n);
    netScratch.pos = new Float32Array(3 * n);
    netScratch.nrm = new Float32Array(3 * n);
    netScratch.idx = new Uint32Array(18 * n);
  }
  const { f, vid, pos, nrm, idx } = netScratch;
  const a = field.bytes.subarray(k0 * m, (k0 + 1) * m), b = field.bytes.subarray(k1 * m, (k1 + 1) * m);
  const sx = 1, sy = nx, sz = nx * ny;
  f.fill(127.5);
  for (let k = 0; k < mz; k++) {
    for (let j = 0; j < my; j++) {
      const src = mx * (j + my * k), dst = 1 + sy * (j + 1) + sz * (k + 1);
      if (tf === 0) for (let i = 0; i < mx; i++) f[dst + i] = a[src + i] - 127.5;
      else for (let i = 0; i < mx; i++) f[dst + i] = a[src + i] + tf * (b[src + i] - a[src + i]) - 127.5;
    }
  }
  const off = [0, sx, sy, sx + sy, sz, sx + sz, sy + sz, sx + sy + sz];
  const EDGES = [0, 1, 2, 3, 4, 5, 6, 7, 0, 2, 1, 3, 4, 6, 5, 7, 0, 4, 1, 5, 2, 6, 3, 7];
  const c = new Float32Array(8);
  let nv = 0, ni = 0;
  vid.fill(-1);
  for (let k = 0; k < nz - 1; k++) {
    for (let j = 0; j < ny - 1; j++) {
      for (let i = 0; i < nx - 1; i++) {
        const base = i + sy * j + sz * k;
        let mask = 0;
        for (let m = 0; m < 8; m++) { c[m] = f[base + off[m]]; if (c[m] < 0) mask |= 1 << m; }
        if (mask === 0 || mask === 255) continue;
        let px = 0, py = 0, pz = 0, cnt = 0;
        for (let e = 0; e < 24; e += 2) {
          const p = EDGES[e], q = EDGES[e + 1];
          if ((c[p] < 0) === (c[q] < 0)) continue;
          const t = c[p] / (c[p] - c[q]);
          px += (p & 1) + t * ((q & 1) - (p & 1));
          py += ((p >> 1) & 1) + t * (((q >> 1) & 1) - ((p >> 1) & 1));
          pz += ((p >> 2) & 1) + t * (((q >> 2) & 1) - ((p >> 2) & 1));
          cnt++;
        }
        const v3 = 3 * nv;
        pos[v3] = o[0] + (i + px / cnt) * h[0];
        pos[v3 + 1] = o[1] + (j + py / cnt) * h[1];
        pos[v3 + 2] = o[2] + (k + pz / cnt) * h[2];
        nrm[v3] = (c[1] + c[3] + c[5] + c[7] - c[0] - c[2] - c[4] - c[6]) / h[0];
        nrm[v3 + 1] = (c[2] + c[3] + c[6] + c[7] - c[0] - c[1] - c[4] - c[5]) / h[1];
        nrm[v3 + 2] = (c[4] + c[5] + c[6] + c[7] - c[0] - c[1] - c[2] - c[3]) / h[2];
        vid[base] = nv++;
        // the quads of the three edges leaving this cell's first corner
        const inside0 = c[0] < 0;
        const quad = (q0, q1, q2, q3) => {
          if (q0 < 0 || q1 < 0 || q2 < 0 || q3 < 0) return;
          idx[ni++] = q0; idx[ni++] = q1; idx[ni++] = q2;
          idx[ni++] = q0; idx[ni++] = q2; idx[ni++] = q3;
        };
        if (inside0 !== (c[1] < 0) && j > 0 && k > 0) quad(vid[base], vid[base - sy], vid[base - sy - sz], vid[base - sz]);
        if (inside0 !== (c[2] < 0) && i > 0 && k > 0) quad(vid[base], vid[base - sx], vid[base - sx - sz], vid[base - sz]);
        if (inside0 !== (c[4] < 0) && i > 0 && j > 0) quad(vid[base], vid[base - sx], vid[base - sx - sy], vid[base - sy]);
      }
    }
  }
  return { pos: pos.subarray(0, 3 * nv), nrm: nrm.subarray(0, 3 * nv), idx: idx.subarray(0, ni) };
}

function compile(vs, fs) {
  const mk = (type, src) => {
    const s = gl.createShader(type);
    gl.shaderSource(s, src);
    gl.compileShader(s);
    if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error('shader: ' + gl.getShaderInfoLog(s));
    return s;
  };
  const p = gl.createProgram();
  gl.attachShader(p, mk(gl.VERTEX_SHADER, vs));
  gl.attachShader(p, mk(gl.FRAGMENT_SHADER, fs));
  gl.linkProgram(p);
  if (!gl.getProgramParameter(p, gl.LINK_STATUS)) throw new Error('link: ' + gl.getProgramInfoLog(p));
  p.u = (name) => gl.getUniformLocation(p, name);
  return p;
}

function initGL() {
  const canvas = $('gl');
  if (Q.get('stats') === '0') $('stats').style.display = 'none';
  if (SHOT) {
    // a picture of the canvas alone, of ?size=WxH pixels
    const [w, h] = (Q.get('size') || '512x512').split('x').map((x) => parseInt(x, 10));
    $('side').style.display = 'none';
    $('stats').style.display = 'none';
    canvas.style.width = w + 'px';
    canvas.style.height = h + 'px';
  }
  gl = canvas.getContext('webgl2', { antialias: antialias(), preserveDrawingBuffer: SHOT });
  if (!gl) throw new Error('this browser has no WebGL2');
  progRay = compile(VS_QUAD, FS_RAY);
  progFlat = compile(VS_QUAD, FS_FLAT);
  progLine = compile(VS_LINE, FS_LINE);
  progMesh = compile(VS_MESH, FS_MESH);
  quad = gl.createBuffer();
  gl.bindBuffer(gl.ARRAY_BUFFER, quad);
  gl.bufferData(gl.ARRAY_BUFFER, new Float32Array([-1, -1, 3, -1, -1, 3]), gl.STATIC_DRAW);
  for (const name of ['g0', 'g1', 'r0', 'r1']) {
    const t = gl.createTexture();
    gl.bindTexture(gl.TEXTURE_3D, t);
    for (const [k, v] of [[gl.TEXTURE_MIN_FILTER, gl.LINEAR], [gl.TEXTURE_MAG_FILTER, gl.LINEAR],
      [gl.TEXTURE_WRAP_S, gl.CLAMP_TO_EDGE], [gl.TEXTURE_WRAP_T, gl.CLAMP_TO_EDGE], [gl.TEXTURE_WRAP_R, gl.CLAMP_TO_EDGE]]) {
      gl.texParameteri(gl.TEXTURE_3D, k, v);
    }
    gl.texImage3D(gl.TEXTURE_3D, 0, gl.R8, 1, 1, 1, 0, gl.RED, gl.UNSIGNED_BYTE, new Uint8Array([255]));
    texUnits[name] = { tex: t, key: null };
  }
  gl.pixelStorei(gl.UNPACK_ALIGNMENT, 1);
  buildLines();
  const box = sceneBox();
  S.target = box.min.map((m, a) => 0.5 * (m + box.max[a]));
  S.extent = Math.max(...box.max.map((m, a) => m - box.min[a]));
  S.radius = 0.5 * Math.hypot(...box.max.map((m, a) => m - box.min[a]));
  resetView();
  attachOrbit(canvas);
}

// multisampling where the GPU does it for free; off for software renderers (SwiftShader,
// llvmpipe), where it costs more than the rest of a frame (BENCHMARKS.md); ?aa=0/1 decides
function antialias() {
  if (Q.has('aa')) return Q.get('aa') !== '0';
  const probe = document.createElement('canvas').getContext('webgl2');
  const ext = probe && probe.getExtension('WEBGL_debug_renderer_info');
  const name = ext ? String(probe.getParameter(ext.UNMASKED_RENDERER_WEBGL)) : '';
  S.rendererName = name;
  const lose = probe && probe.getExtension('WEBGL_lose_context');
  if (lose) lose.loseContext();
  return !/swiftshader|llvmpipe|software/i.test(name);
}

function gridBox() {
  const i = S.info;
  const min = [0, 1, 2].map((a) => i.origin[a]);
  const max = [0, 1, 2].map((a) => i.origin[a] + (i.dims[a] - 1) * i.spacing[a]);
  if (i.space === 2) { min[2] = 0; max[2] = 1; }
  return { min, max };
}

// the tank: the sweep's domain (parameters.json), else model.json's tank, else none
function tankBox() {
  const p = S.info.parameters, t = S.info.tank;
  if (p) return { min: p.domain_min, max: p.domain_max };
  return t ? { min: t.min, max: t.max } : null;
}
// what the camera frames: the grid's box and the tank's
function sceneBox() {
  const b = gridBox(), tank = tankBox();
  if (!tank) return b;
  const lo = tank.min.slice(0, 3), hi = tank.max.slice(0, 3);
  if (lo.length < 3) { lo.push(b.min[2]); hi.push(b.max[2]); }
  if (S.info.space === 2) { lo[2] = b.min[2]; hi[2] = b.max[2]; }
  return { min: b.min.map((m, a) => Math.min(m, lo[a])), max: b.max.map((m, a) => Math.max(m, hi[a])) };
}
// the tank and its obstacles as lines (rectangles in the plane for 2D), else the grid's box (3D)
function buildLines() {
  const segs = [];
  const flat = S.info.space === 2, zc = 0.5 * (gridBox().min[2] + gridBox().max[2]);
  const addBox = (lo, hi) => {
    if (flat) {
      const c = [[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]];
      for (let k = 0; k < 4; k++) segs.push(...c[k], zc, ...c[(k + 1) % 4], zc);
      return;
    }
    const c = (m) => [m & 1 ? hi[0] : lo[0], m & 2 ? hi[1] : lo[1], m & 4 ? hi[2] : lo[2]];
    for (let m = 0; m < 8; m++) for (const bit of [1, 2, 4]) if (!(m & bit)) segs.push(...c(m), ...c(m | bit));
  };
  const p = S.info.parameters, tank = tankBox();
  const z = (v, d) => (v.length > 2 ? v : [v[0], v[1], d]);
  if (tank) {
    addBox(z(tank.min, 0), z(tank.max, 0));
    for (const o of p ? p.obstacles : []) addBox(o.min, o.max);
  } else if (!flat) {
    const b = gridBox();
    addBox(b.min, b.max);
  }
  lineCount = segs.length / 3;
  lineBuf = gl.createBuffer();
  gl.bindBuffer(gl.ARRAY_BUFFER, lineBuf);
  gl.bufferData(gl.ARRAY_BUFFER, new Float32Array(segs), gl.STATIC_DRAW);
}

// ---------------------------------------------------------------- camera
// the whole scene box in view: its bounding sphere inside the narrower of the two fields of view
const FOVY = 0.7;
function resetView() {
  S.yaw = 0.6; S.pitch = 0.45;
  const c = gl.canvas, aspect = Math.max(0.2, (c.clientWidth || 4) / (c.clientHeight || 3));
  const fov = Math.min(FOVY, 2 * Math.atan(Math.tan(FOVY / 2) * aspect));
  S.dist = 1.05 * S.radius / Math.sin(fov / 2);
  S.dirty = true;
}
function attachOrbit(canvas) {
  let drag = null;
  canvas.addEventListener('pointerdown', (e) => { drag = [e.clientX, e.clientY]; canvas.setPointerCapture(e.pointerId); });
  canvas.addEventListener('pointerup', () => { drag = null; });
  canvas.addEventListener('pointermove', (e) => {
    if (!drag || S.info.space === 2) return;
    S.yaw -= (e.clientX - drag[0]) * 0.008;
    S.pitch = Math.max(-1.5, Math.min(1.5, S.pitch + (e.clientY - drag[1]) * 0.008));
    drag = [e.clientX, e.clientY];
    S.dirty = true;
  });
  canvas.addEventListener('wheel', (e) => { e.preventDefault(); S.dist *= Math.exp(e.deltaY * 0.001); S.dirty = true; }, { passive: false });
  canvas.addEventListener('dblclick', resetView);
}

const M = {
  mul(a, b) { const r = new Float32Array(16); for (let i = 0; i < 4; i++) for (let j = 0; j < 4; j++) { let s = 0; for (let k = 0; k < 4; k++) s += a[k * 4 + j] * b[i * 4 + k]; r[i * 4 + j] = s; } return r; },
  persp(fovy, aspect, n, f) { const t = 1 / Math.tan(fovy / 2); return new Float32Array([t / aspect, 0, 0, 0, 0, t, 0, 0, 0, 0, (f + n) / (n - f), -1, 0, 0, 2 * f * n / (n - f), 0]); },
  ortho(l, r, b, t, n, f) { return new Float32Array([2 / (r - l), 0, 0, 0, 0, 2 / (t - b), 0, 0, 0, 0, -2 / (f - n), 0, -(r + l) / (r - l), -(t + b) / (t - b), -(f + n) / (f - n), 1]); },
  lookAt(e, c, up) {
    const sub = (a, b) => a.map((x, i) => x - b[i]);
    const norm = (a) => { const l = Math.hypot(...a); return a.map((x) => x / l); };
    const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
    const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    const zf = norm(sub(e, c)), xs = norm(cross(up, zf)), ys = cross(zf, xs);
    return new Float32Array([xs[0], ys[0], zf[0], 0, xs[1], ys[1], zf[1], 0, xs[2], ys[2], zf[2], 0, -dot(xs, e), -dot(ys, e), -dot(zf, e), 1]);
  },
  invert(m) {
    const a = Array.from(m), inv = new Float32Array(16);
    const r = [0, 1, 2, 3].map((i) => [0, 1, 2, 3].map((j) => a[j * 4 + i]).concat([0, 1, 2, 3].map((j) => (i === j ? 1 : 0))));
    for (let c = 0; c < 4; c++) {
      let p = c;
      for (let i = c + 1; i < 4; i++) if (Math.abs(r[i][c]) > Math.abs(r[p][c])) p = i;
      [r[c], r[p]] = [r[p], r[c]];
      const d = r[c][c];
      for (let j = 0; j < 8; j++) r[c][j] /= d;
      for (let i = 0; i < 4; i++) if (i !== c) { const f = r[i][c]; for (let j = 0; j < 8; j++) r[i][j] -= f * r[c][j]; }
    }
    for (let i = 0; i < 4; i++) for (let j = 0; j < 4; j++) inv[j * 4 + i] = r[i][4 + j];
    return inv;
  },
};

// view-projection: the orbit camera, or for ?view=front (and 2D) an orthographic view along −z
// that maps the grid's x/y box onto the canvas exactly
function viewProj(w, h) {
  const b = Q.get('view') === 'front' ? gridBox() : sceneBox();
  if (S.info.space === 2 || Q.get('view') === 'front') {
    let [l, r, bo, t] = [b.min[0], b.max[0], b.min[1], b.max[1]];
    if (Q.get('view') !== 'front') {
      const cx = 0.5 * (l + r), cy = 0.5 * (bo + t);
      let hw = 0.5 * (r - l) * 1.04, hh = 0.5 * (t - bo) * 1.04;
      if (hw / hh < w / h) hw = hh * w / h; else hh = hw * h / w;
      [l, r, bo, t] = [cx - hw, cx + hw, cy - hh, cy + hh];
    }
    const zc = 0.5 * (b.min[2] + b.max[2]), depth = b.max[2] - b.min[2] + 1;
    const view = M.lookAt([0, 0, zc + depth], [0, 0, zc], [0, 1, 0]);
    return M.mul(M.ortho(l, r, bo, t, 0.01, 3 * depth), view);
  }
  const c = S.target;
  const e = [c[0] + S.dist * Math.cos(S.pitch) * Math.sin(S.yaw), c[1] + S.dist * Math.sin(S.pitch), c[2] + S.dist * Math.cos(S.pitch) * Math.cos(S.yaw)];
  const view = M.lookAt(e, c, [0, 1, 0]);
  return M.mul(M.persp(FOVY, w / h, 0.01 * S.extent, 20 * S.extent), view);
}

// ---------------------------------------------------------------- drawing
function upload(unit, field, k) {
  const u = texUnits[unit];
  const key = field.serial + ':' + k;
  if (u.key === key) return;
  const [nx, ny, nz] = field.h.dims;
  gl.bindTexture(gl.TEXTURE_3D, u.tex);
  gl.texImage3D(gl.TEXTURE_3D, 0, gl.R8, nx, ny, nz, 0, gl.RED, gl.UNSIGNED_BYTE,
    field.bytes.subarray(k * field.slice, (k + 1) * field.slice));
  u.key = key;
}

function draw() {
  const canvas = gl.canvas;
  const dpr = SHOT ? 1 : (window.devicePixelRatio || 1);
  const w = Math.max(1, Math.round(canvas.clientWidth * dpr)), h = Math.max(1, Math.round(canvas.clientHeight * dpr));
  if (canvas.width !== w || canvas.height !== h) { canvas.width = w; canvas.height = h; }
  gl.viewport(0, 0, w, h);
  gl.clearColor(0.114, 0.129, 0.149, 1);
  gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
  if (!S.gen) return;
  const T = S.info.dims[3];
  const k0 = Math.min(T - 1, Math.floor(S.t)), k1 = Math.min(T - 1, k0 + 1), tf = S.t - k0;
  if (S.info.space === 3 && RENDER === 'mesh') { drawMeshes(w, h, k0, k1, tf); drawLines(viewProj(w, h)); showTime(); return; }
  // a single time node (the first answer for a new α) stands for every time
  const single = S.gen.h.dims[3] === 1;
  upload('g0', S.gen, single ? 0 : k0);
  upload('g1', S.gen, single ? 0 : k1);
  const ov = S.ref ? (S.overlay === 'reference' ? 1 : 2) : 0;
  if (S.ref) { upload('r0', S.ref, k0); upload('r1', S.ref, k1); }
  const VP = viewProj(w, h);
  const b = gridBox();
  const prog = S.info.space === 2 ? progFlat : progRay;
  gl.useProgram(prog);
  ['g0', 'g1', 'r0', 'r1'].forEach((name, i) => {
    gl.activeTexture(gl.TEXTURE0 + i);
    gl.bindTexture(gl.TEXTURE_3D, texUnits[name].tex);
    gl.uniform1i(prog.u(name), i);
  });
  gl.uniform1f(prog.u('tf'), tf);
  gl.uniform3fv(prog.u('boxMin'), b.min);
  gl.uniform3fv(prog.u('boxMax'), b.max);
  gl.uniform3fv(prog.u('texel'), S.gen.h.dims.slice(0, 3).map((n) => 1 / n));
  gl.uniformMatrix4fv(prog.u('invVP'), false, M.invert(VP));
  gl.uniform1i(prog.u('overlay'), ov);
  if (prog === progRay) {
    gl.uniformMatrix4fv(prog.u('VP'), false, VP);
    gl.uniform1f(prog.u('stepLen'), 0.5 * Math.min(...S.gen.h.spacing.slice(0, 3)));
    gl.uniform1f(prog.u('band'), S.gen.h.band);
  }
  gl.enable(gl.DEPTH_TEST);
  gl.enable(gl.BLEND);
  gl.blendFunc(gl.SRC_ALPHA, gl.ONE_MINUS_SRC_ALPHA);
  gl.bindBuffer(gl.ARRAY_BUFFER, quad);
  const loc = gl.getAttribLocation(prog, 'pos');
  gl.enableVertexAttribArray(loc);
  gl.vertexAttribPointer(loc, 2, gl.FLOAT, false, 0, 0);
  gl.drawArrays(gl.TRIANGLES, 0, 3);
  drawLines(VP);
  showTime();
}

function drawLines(VP) {
  if (lineCount > 0 && Q.get('lines') !== '0') {
    if (S.info.space === 2) gl.disable(gl.DEPTH_TEST);
    gl.useProgram(progLine);
    gl.uniformMatrix4fv(progLine.u('VP'), false, VP);
    gl.uniform4fv(progLine.u('tint'), [0.75, 0.8, 0.85, 0.8]);
    gl.bindBuffer(gl.ARRAY_BUFFER, lineBuf);
    const l = gl.getAttribLocation(progLine, 'pos');
    gl.enableVertexAttribArray(l);
    gl.vertexAttribPointer(l, 3, gl.FLOAT, false, 0, 0);
    gl.drawArrays(gl.LINES, 0, lineCount);
  }
}

function showTime() {
  const dt = S.info.spacing[3];
  $('timeval').textContent = 't ' + (S.info.origin[3] + S.t * dt).toFixed(3) + ' s (node ' + S.t.toFixed(1) + ')';
  $('time').value = S.t;
  $('stats').textContent = (S.gen.fetchMs ? 'request ' + S.gen.fetchMs.toFixed(1) + ' ms · generate ' + S.gen.generateMs.toFixed(1) + ' ms' : '');
}

// the mesh of a field at (k0, k1, tf), made once per field and time and kept in GPU buffers
function meshOf(slot, field, k0, k1, tf) {
  const key = field.serial + ':' + k0 + ':' + k1 + ':' + tf.toFixed(4);
  let m = meshes[slot];
  if (m && m.key === key) return m;
  if (!m) {
    m = meshes[slot] = { pos: gl.createBuffer(), nrm: gl.createBuffer(), idx: gl.createBuffer(), vao: gl.createVertexArray() };
    gl.bindVertexArray(m.vao);
    for (const [buf, name] of [[m.pos, 'pos'], [m.nrm, 'nrm']]) {
      const loc = gl.getAttribLocation(progMesh, name);
      gl.bindBuffer(gl.ARRAY_BUFFER, buf);
      gl.enableVertexAttribArray(loc);
      gl.vertexAttribPointer(loc, 3, gl.FLOAT, false, 0, 0);
    }
    gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, m.idx);
    gl.bindVertexArray(null);
  }
  const t0 = performance.now();
  const net = surfaceNets(field, k0, k1, tf);
  netTimes.push(performance.now() - t0);
  gl.bindBuffer(gl.ARRAY_BUFFER, m.pos);
  gl.bufferData(gl.ARRAY_BUFFER, net.pos, gl.DYNAMIC_DRAW);
  gl.bindBuffer(gl.ARRAY_BUFFER, m.nrm);
  gl.bufferData(gl.ARRAY_BUFFER, net.nrm, gl.DYNAMIC_DRAW);
  gl.bindVertexArray(m.vao);
  gl.bufferData(gl.ELEMENT_ARRAY_BUFFER, net.idx, gl.DYNAMIC_DRAW);
  gl.bindVertexArray(null);
  m.count = net.idx.length;
  m.key = key;
  return m;
}

function drawMeshes(w, h, k0, k1, tf) {
  const VP = viewProj(w, h);
  const inv = M.invert(VP);
  const un = (x, y, z) => { const v = [0, 1, 2, 3].map((r) => inv[r] * x + inv[4 + r] * y + inv[8 + r] * z + inv[12 + r]); return v.slice(0, 3).map((c) => c / v[3]); };
  const near = un(0, 0, -1), far = un(0, 0, 1);
  const dir = far.map((c, a) => c - near[a]), len = Math.hypot(...dir);
  const ortho = S.info.space === 2 || Q.get('view') === 'front';
  const c = S.target;
  const eye = [c[0] + S.dist * Math.cos(S.pitch) * Math.sin(S.yaw), c[1] + S.dist * Math.sin(S.pitch), c[2] + S.dist * Math.cos(S.pitch) * Math.cos(S.yaw)];
  gl.useProgram(progMesh);
  gl.uniformMatrix4fv(progMesh.u('VP'), false, VP);
  gl.uniform3fv(progMesh.u('eye'), eye);
  gl.uniform1i(progMesh.u('ortho'), ortho ? 1 : 0);
  gl.uniform3fv(progMesh.u('viewDir'), dir.map((x) => x / len));
  gl.enable(gl.DEPTH_TEST);
  gl.disable(gl.CULL_FACE);
  const draws = [['gen', S.gen, [0.30, 0.58, 0.92], 1.0]];
  if (S.ref) draws.push(['ref', S.ref, S.overlay === 'reference' ? [0.95, 0.55, 0.2] : [0.75, 0.75, 0.75], 0.55]);
  for (const [slot, field, base, alpha] of draws) {
    const single = field.h.dims[3] === 1;
    const m = single ? meshOf(slot, field, 0, 0, 0) : meshOf(slot, field, k0, k1, tf);
    // the overlay: translucent, and pulled towards the eye where it coincides with the generated
    // surface (no z-fighting)
    if (alpha < 1) { gl.enable(gl.BLEND); gl.blendFunc(gl.SRC_ALPHA, gl.ONE_MINUS_SRC_ALPHA); gl.depthMask(false); gl.enable(gl.POLYGON_OFFSET_FILL); gl.polygonOffset(-1, -4); } else { gl.disable(gl.BLEND); gl.depthMask(true); gl.disable(gl.POLYGON_OFFSET_FILL); }
    gl.uniform3fv(progMesh.u('base'), base);
    gl.uniform1f(progMesh.u('alpha'), alpha);
    gl.bindVertexArray(m.vao);
    gl.drawElements(gl.TRIANGLES, m.count, gl.UNSIGNED_INT, 0);
    gl.bindVertexArray(null);
  }
  gl.depthMask(true);
  gl.disable(gl.POLYGON_OFFSET_FILL);
}

let lastFrame = null;
function frame(now) {
  const T = S.gen ? S.gen.h.dims[3] : 1;
  if (S.playing && T > 1 && lastFrame !== null && !benchRunning && busy === 0) {
    S.t = (S.t + (now - lastFrame) / 1000 * S.speed * 10) % (T - 1);
    S.dirty = true;
  }
  lastFrame = now;
  if (S.dirty && !benchRunning) { draw(); S.dirty = false; }
  requestAnimationFrame(frame);
}

// ---------------------------------------------------------------- benchmark and shots
let benchRunning = false;
const stats = (xs) => { const s = [...xs].sort((a, b) => a - b); return { min: s[0], median: s[Math.floor(s.length / 2)], max: s[s.length - 1] }; };
const sync = () => gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, new Uint8Array(4));
const nextFrame = () => new Promise((r) => requestAnimationFrame(r));

// ?bench=N: N α changes along a closed path (clicks: one at a time, with the page's frame loop and
// playback running as for a user), each timed from the request to the presented picture
// (generate + transfer + mesh/upload + draw, fenced by readPixels); then playback over time.
// The drag (continuous input events) is measured from outside: scripts/serve_page.py drag.
async function runBench(n) {
  const drag = [], gen = [], fetchT = [], drawT = [], fullT = [];
  S.t = Math.floor(S.info.dims[3] / 2);
  for (let i = 0; i < n; i++) {
    const alpha = S.alpha.map((_, j) => 0.5 + 0.45 * Math.sin(2 * Math.PI * (j + 1) * i / n + j));
    S.alpha = alpha;
    const t0 = performance.now();
    const r = await generateOnce(alpha);
    const t2 = performance.now();
    drag.push(t2 - t0); fetchT.push(r.first.fetchMs); drawT.push(t2 - t0 - r.first.fetchMs); gen.push(r.first.generateMs);
    await r.full;
    fullT.push(performance.now() - t0);
  }
  benchRunning = true;
  const dragNets = netTimes.splice(0);
  const T = S.gen.h.dims[3];
  const play = [];
  let start = null, frames = 0;
  for (let i = 0; i < 120; i++) {
    const now = await nextFrame();
    if (start === null) start = now;
    const t0 = performance.now();
    S.t = (i * 0.37) % Math.max(1, T - 1);
    draw(); sync();
    play.push(performance.now() - t0);
    frames++;
  }
  const rafFps = (frames - 1) / ((performance.now() - start) / 1000);
  const res = {
    kind: 'bench', n, dims: S.gen.h.dims, bytes: S.gen.bytes.length,
    canvas: [gl.canvas.width, gl.canvas.height],
    click_ms: stats(drag), request_ms: stats(fetchT), whole_sdf_ms: stats(fullT), upload_draw_ms: stats(drawT), generate_ms: stats(gen),
    playback_frame_ms: stats(play), render: S.info.space === 3 ? RENDER : 'contour',
    mesh_ms: dragNets.length ? stats(dragNets) : null, playback_mesh_ms: netTimes.length ? stats(netTimes.splice(0)) : null, playback_fps_bound: 1000 / stats(play).median, raf_fps: rafFps,
    renderer: S.rendererName || gl.getParameter(gl.RENDERER), antialias: gl.getContextAttributes().antialias,
  };
  $('report').textContent = JSON.stringify(res, null, 1);
  benchRunning = false;
  await report(res);
}

// for scripts/serve_page.py drag: the slider's input events and the pictures presented
window.dragLog = () => JSON.stringify({ inputs, presented, requests: requestTimes });

// ?shot=1: draw α (and ?t, ?view=front) once and send the picture
async function runShot() {
  while (!S.gen || inFlight) await nextFrame();
  if (S.overlay !== 'none') while (!S.ref) await nextFrame();
  draw();
  const png = gl.canvas.toDataURL('image/png');
  await report({ kind: 'shot', alpha: S.alpha, t: S.t, width: gl.canvas.width, height: gl.canvas.height, png });
}

async function main() {
  S.info = await (await fetch('/model')).json();
  buildUI();
  initGL();
  await requestGenerate();
  overlayChanged();
  draw();
  requestAnimationFrame(frame);
  await report({ kind: 'loaded', renderer: gl.getParameter(gl.RENDERER) });
  if (Q.has('bench')) await runBench(Math.max(1, parseInt(Q.get('bench'), 10) || 100));
  if (SHOT) await runShot();
}
main().catch((e) => { $('report').textContent = String(e); console.error(e); });
