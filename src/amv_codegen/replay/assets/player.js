// The replay player of amv-codegen (amv_codegen/replay/assets/player.js, BSD-3-Clause).
// It reads the run's data (script#replay-data, written by amv_codegen.replay.page), draws the
// plots on 2D canvases and, with three.js (vendored, inlined in the page as text and loaded as
// blob: modules), poses the vehicle's meshes at the logged frames.  Every pose is computed in
// Python; this file only interpolates between frames.  Nothing here fetches anything: the page's
// Content-Security-Policy forbids every request.
(function () {
  'use strict';

  const $ = (id) => document.getElementById(id);
  const root = document.documentElement;

  // --------------------------------------------------------------- data
  const littleEndian = new Uint8Array(new Float32Array([1]).buffer)[3] === 0x3f;

  function bytesOf(b64) {
    const bin = atob(b64 || '');
    const bytes = new Uint8Array(bin.length);
    for (let i = 0; i < bin.length; i++) bytes[i] = bin.charCodeAt(i);
    return bytes;
  }

  // little-endian base64 numbers as a typed array: Float32Array, Int16Array, Uint16Array or Uint32Array
  const GETTERS = { Float32Array: 'getFloat32', Int16Array: 'getInt16', Uint16Array: 'getUint16', Uint32Array: 'getUint32' };
  function typed(b64, Type) {
    const bytes = bytesOf(b64);
    if (littleEndian) return new Type(bytes.buffer);
    const view = new DataView(bytes.buffer), size = Type.BYTES_PER_ELEMENT, out = new Type(bytes.length / size);
    const get = GETTERS[Type.name];
    for (let i = 0; i < out.length; i++) out[i] = view[get](size * i, true);
    return out;
  }

  const f32 = (b64) => typed(b64, Float32Array);

  const data = JSON.parse($('replay-data').textContent);
  const fr = data.frames;
  const N = fr.n;
  const T = f32(fr.t);
  const nl = data.geometry.links.length;
  const F = {
    base_p: f32(fr.base_p), base_q: f32(fr.base_q), link_p: f32(fr.link_p), link_q: f32(fr.link_q),
    ee_p: f32(fr.ee_p), ee_q: f32(fr.ee_q), thrust: fr.thrust ? f32(fr.thrust) : null,
    rotor_thrust: fr.rotor_thrust ? f32(fr.rotor_thrust) : null,
  };
  const t0 = N ? T[0] : 0, t1 = N ? T[N - 1] : 0;

  // frame index k and fraction a with t in [T[k], T[k+1]] (binary search: the last frame may be closer)
  function locate(t) {
    if (N === 0) return [0, 0];
    if (t <= T[0]) return [0, 0];
    if (t >= T[N - 1]) return [N - 1, 0];
    let lo = 0, hi = N - 1;
    while (hi - lo > 1) { const mid = (lo + hi) >> 1; if (T[mid] <= t) lo = mid; else hi = mid; }
    return [lo, (t - T[lo]) / (T[hi] - T[lo])];
  }

  // --------------------------------------------------------------- state
  const state = { t: t0, playing: false, speed: 1, follow: false, trail: true, view: [t0, t1], hover: null };
  const listeners = [];
  const onTime = (f) => listeners.push(f);

  function setTime(t, { fromSlider = false } = {}) {
    state.t = Math.min(Math.max(Number.isFinite(t) ? t : t0, t0), t1);
    if (!fromSlider) $('scrub').value = String(state.t);
    $('time').textContent = `t = ${state.t.toFixed(2)} / ${t1.toFixed(2)} s`;
    root.dataset.time = state.t.toFixed(4);
    for (const f of listeners) f(state.t);
  }

  // --------------------------------------------------------------- summary panel
  function fillSummary() {
    const meta = data.meta;
    document.title = meta.title;
    $('title').textContent = meta.title;
    const badge = $('outcome');
    badge.textContent = meta.outcome.text;
    badge.className = 'badge ' + meta.outcome.kind;
    const table = $('summary');
    for (const [label, value] of meta.rows) {
      const tr = table.insertRow();
      tr.insertCell().textContent = label;
      tr.insertCell().textContent = value;
    }
    const notes = $('notes');
    for (const note of meta.notes) {
      const li = document.createElement('li');
      li.textContent = note;
      notes.appendChild(li);
    }
    const gains = $('gains');
    if (meta.gains) {
      for (const [section, values] of Object.entries(meta.gains)) {
        for (const [key, value] of Object.entries(values)) {
          const tr = gains.insertRow();
          tr.insertCell().textContent = `${section}.${key}`;
          tr.insertCell().textContent = Array.isArray(value) ? value.map(fmt).join(', ') : fmt(value);
        }
      }
    } else {
      gains.insertRow().insertCell().textContent = meta.gains_note;
    }
  }

  function fmt(v) {
    if (typeof v !== 'number') return String(v);
    if (v === 0) return '0';
    const a = Math.abs(v);
    return a >= 1e4 || a < 1e-3 ? v.toExponential(3) : String(Number(v.toPrecision(6)));
  }

  // a readout: 4 significant digits
  function short(v) {
    const a = Math.abs(v);
    return a !== 0 && (a >= 1e4 || a < 1e-2) ? v.toExponential(3) : v.toPrecision(4);
  }

  // --------------------------------------------------------------- plots
  const plots = [];

  function niceTicks(lo, hi, count) {
    const span = hi - lo;
    if (!(span > 0)) return [lo];
    const raw = span / count, mag = Math.pow(10, Math.floor(Math.log10(raw)));
    const step = [1, 2, 5, 10].map((m) => m * mag).find((s) => s >= raw);
    const ticks = [];
    for (let v = Math.ceil(lo / step) * step; v <= hi + 1e-9 * step; v += step) ticks.push(Math.abs(v) < 1e-12 * step ? 0 : v);
    return ticks;
  }

  function tickText(v, step) {
    if (v === 0) return '0';
    const a = Math.abs(v);
    if (a >= 1e4 || a < 1e-3) return v.toExponential(0);
    const digits = Math.max(0, Math.min(6, -Math.floor(Math.log10(step || a) + 1e-9)));
    return v.toFixed(digits);
  }

  class Plot {
    constructor(spec) {
      this.spec = spec;
      // without an envelope (the full-rate log does not leave the frames' curve) lo = hi = v
      this.series = spec.series.map((s) => {
        const v = f32(s.v);
        return { ...s, v, lo: s.lo ? f32(s.lo) : v, hi: s.hi ? f32(s.hi) : v, envelope: !!s.lo };
      });
      const box = document.createElement('div');
      box.className = 'plot';
      box.dataset.plot = spec.id;
      const title = document.createElement('div');
      title.className = 'plot-title';
      title.textContent = `${spec.title} [${spec.unit}]`;
      const stack = document.createElement('div');
      stack.className = 'plot-stack';
      this.base = document.createElement('canvas');
      this.over = document.createElement('canvas');
      this.over.className = 'plot-cursor';
      stack.append(this.base, this.over);
      this.legend = document.createElement('div');
      this.legend.className = 'legend';
      this.values = this.series.map((s) => {
        const item = document.createElement('span');
        const sw = document.createElement('i');
        sw.style.background = s.color;
        const label = document.createElement('b');
        label.textContent = s.name;
        const val = document.createElement('span');
        item.append(sw, label, val);
        this.legend.appendChild(item);
        return val;
      });
      box.append(title, stack, this.legend);
      $('plots').appendChild(box);
      this.margin = { l: 54, r: 8, t: 6, b: 18 };
      this.attach();
    }

    get width() { return this.over.clientWidth; }
    get height() { return this.over.clientHeight; }

    x(t) { const m = this.margin, [a, b] = state.view; return m.l + (t - a) / (b - a) * (this.width - m.l - m.r); }
    tAt(px) { const m = this.margin, [a, b] = state.view; return a + (px - m.l) / (this.width - m.l - m.r) * (b - a); }
    y(v) {
      const m = this.margin, [lo, hi] = this.range;
      const f = this.spec.log ? (Math.log10(v) - Math.log10(lo)) / (Math.log10(hi) - Math.log10(lo)) : (v - lo) / (hi - lo);
      return this.height - m.b - f * (this.height - m.t - m.b);
    }

    autoscale() {
      const [k0] = locate(state.view[0]), [k1] = locate(state.view[1]);
      let lo = Infinity, hi = -Infinity;
      const ok = (v) => Number.isFinite(v) && (!this.spec.log || v > 0);
      for (const s of this.series) {
        for (let k = k0; k <= Math.min(k1 + 1, N - 1); k++) {
          if (ok(s.lo[k])) lo = Math.min(lo, s.lo[k]);
          if (ok(s.hi[k])) hi = Math.max(hi, s.hi[k]);
        }
      }
      for (const r of this.spec.refs || []) {
        if (this.spec.log && lo < Infinity && (r.value < lo / 30 || r.value > hi * 30)) continue;
        lo = Math.min(lo, r.value); hi = Math.max(hi, r.value);
      }
      if (!(lo <= hi)) { lo = this.spec.log ? 1e-6 : -1; hi = this.spec.log ? 1 : 1; }
      if (this.spec.log) {
        const a = Math.floor(Math.log10(lo)), b = Math.ceil(Math.log10(hi));
        this.range = [Math.pow(10, a), Math.pow(10, b === a ? a + 1 : b)];
      } else {
        const pad = hi > lo ? 0.06 * (hi - lo) : Math.max(Math.abs(hi) * 0.1, 1e-9);
        this.range = [lo - pad, hi + pad];
      }
    }

    resize() {
      const dpr = window.devicePixelRatio || 1;
      const key = `${this.over.clientWidth}x${this.over.clientHeight}@${dpr}`;
      if (key === this.sized) return;  // the observer also reports sizes that did not change
      this.sized = key;
      for (const c of [this.base, this.over]) {
        c.width = Math.max(1, Math.round(c.clientWidth * dpr));
        c.height = Math.max(1, Math.round(c.clientHeight * dpr));
        c.getContext('2d').setTransform(dpr, 0, 0, dpr, 0, 0);
      }
      this.draw();
    }

    draw() {
      this.autoscale();
      const g = this.base.getContext('2d'), w = this.width, h = this.height, m = this.margin;
      g.clearRect(0, 0, w, h);
      g.font = '10px system-ui, sans-serif';
      g.strokeStyle = '#d8dde3'; g.fillStyle = '#4a5568'; g.lineWidth = 1;
      // y grid and labels
      let yt;
      if (this.spec.log) {
        yt = [];
        for (let e = Math.round(Math.log10(this.range[0])); e <= Math.round(Math.log10(this.range[1])); e++) yt.push(Math.pow(10, e));
        if (yt.length > 6) yt = yt.filter((_, i) => i % Math.ceil(yt.length / 6) === 0);
      } else yt = niceTicks(this.range[0], this.range[1], 4);
      const ystep = yt.length > 1 ? Math.abs(yt[1] - yt[0]) : 0;
      g.textAlign = 'right'; g.textBaseline = 'middle';
      for (const v of yt) {
        const py = Math.round(this.y(v)) + 0.5;
        g.beginPath(); g.moveTo(m.l, py); g.lineTo(w - m.r, py); g.stroke();
        g.fillText(this.spec.log ? v.toExponential(0) : tickText(v, ystep), m.l - 4, py);
      }
      // x grid and labels
      const xt = niceTicks(state.view[0], state.view[1], Math.max(2, Math.floor((w - m.l) / 70)));
      const xstep = xt.length > 1 ? xt[1] - xt[0] : 1;
      g.textAlign = 'center'; g.textBaseline = 'top';
      for (const v of xt) {
        const px = Math.round(this.x(v)) + 0.5;
        g.beginPath(); g.moveTo(px, m.t); g.lineTo(px, h - m.b); g.stroke();
        g.fillText(tickText(v, xstep), px, h - m.b + 3);
      }
      g.save();
      g.beginPath(); g.rect(m.l, m.t, w - m.l - m.r, h - m.t - m.b); g.clip();
      for (const r of this.spec.refs || []) {
        const py = this.y(r.value);
        g.setLineDash([4, 3]); g.strokeStyle = r.color; g.beginPath(); g.moveTo(m.l, py); g.lineTo(w - m.r, py); g.stroke();
        g.setLineDash([]); g.fillStyle = r.color; g.textAlign = 'left'; g.textBaseline = 'bottom';
        g.fillText(r.label, m.l + 3, py - 1);
      }
      const [k0] = locate(state.view[0]);
      const k1 = Math.min(locate(state.view[1])[0] + 1, N - 1);
      for (const s of this.series) {
        const cols = this.columns(s, k0, k1);
        // the envelope (min and max of the full-rate log between two frames) as a band, then the frames' samples
        if (s.envelope) {
          g.globalAlpha = 0.22; g.fillStyle = s.color;
          for (const run of cols) {
            g.beginPath();
            run.forEach((c, i) => (i ? g.lineTo(c.px, this.y(c.hi) - 0.5) : g.moveTo(c.px, this.y(c.hi) - 0.5)));
            for (let i = run.length - 1; i >= 0; i--) g.lineTo(run[i].px, this.y(run[i].lo) + 0.5);
            g.closePath(); g.fill();
          }
          g.globalAlpha = 1;
        }
        g.strokeStyle = s.color; g.lineWidth = 1.3; g.setLineDash(s.dash ? [5, 3] : []);
        g.beginPath();
        for (const run of cols) {
          run.forEach((c, i) => {
            if (i) g.lineTo(c.px, this.y(c.first)); else g.moveTo(c.px, this.y(c.first));
            if (c.vmin !== c.vmax) { g.lineTo(c.px, this.y(c.vmin)); g.lineTo(c.px, this.y(c.vmax)); }
            g.lineTo(c.px, this.y(c.last));
          });
        }
        g.stroke();
        g.setLineDash([]);
      }
      g.restore();
      g.strokeStyle = '#8a94a3'; g.strokeRect(m.l + 0.5, m.t + 0.5, w - m.l - m.r - 1, h - m.t - m.b - 1);
      this.drawCursor();
    }

    // frames k0..k1 of a series reduced to one entry per pixel column (first, last, min and max of the
    // samples, min and max of the envelope), in runs of finite values: a plot costs its width, not its frames
    columns(s, k0, k1) {
      const runs = [];
      let run = [], c = null;
      const ok = (v) => Number.isFinite(v) && (!this.spec.log || v > 0);
      for (let k = k0; k <= k1; k++) {
        const v = s.v[k];
        if (!ok(v)) { if (run.length) runs.push(run); run = []; c = null; continue; }
        const px = Math.round(this.x(T[k]) * 2) / 2;
        const lo = ok(s.lo[k]) ? Math.min(s.lo[k], v) : v, hi = ok(s.hi[k]) ? Math.max(s.hi[k], v) : v;
        if (c && c.px === px) {
          c.last = v; c.vmin = Math.min(c.vmin, v); c.vmax = Math.max(c.vmax, v);
          c.lo = Math.min(c.lo, lo); c.hi = Math.max(c.hi, hi);
        } else {
          c = { px, first: v, last: v, vmin: v, vmax: v, lo, hi };
          run.push(c);
        }
      }
      if (run.length) runs.push(run);
      return runs;
    }

    drawCursor() {
      const g = this.over.getContext('2d'), w = this.width, h = this.height, m = this.margin;
      g.clearRect(0, 0, w, h);
      const show = (t, color, dash) => {
        const px = this.x(t);
        if (px < m.l - 0.5 || px > w - m.r + 0.5) return null;
        g.strokeStyle = color; g.lineWidth = 1.5; g.setLineDash(dash);
        g.beginPath(); g.moveTo(px, m.t); g.lineTo(px, h - m.b); g.stroke();
        g.setLineDash([]);
        return px;
      };
      if (state.hover !== null) show(state.hover, '#9aa5b1', [3, 3]);
      const px = show(state.t, '#111827', []);
      this.over.dataset.cursorX = px === null ? 'off' : px.toFixed(1);
      const [k, a] = locate(state.hover !== null ? state.hover : state.t);
      this.series.forEach((s, i) => {
        const v = N ? (a > 0 && k + 1 < N ? s.v[k] + a * (s.v[k + 1] - s.v[k]) : s.v[k]) : NaN;
        this.values[i].textContent = Number.isFinite(v) ? ' ' + short(v) : ' -';
        if (px !== null && state.hover === null && Number.isFinite(v) && (!this.spec.log || v > 0)) {
          g.fillStyle = s.color; g.beginPath(); g.arc(px, this.y(v), 2.5, 0, 2 * Math.PI); g.fill();
        }
      });
    }

    attach() {
      const el = this.over;
      let dragging = false;
      const tOf = (ev) => this.tAt(ev.clientX - el.getBoundingClientRect().left);
      el.addEventListener('pointerdown', (ev) => { dragging = true; el.setPointerCapture(ev.pointerId); pause(); setTime(tOf(ev)); });
      el.addEventListener('pointermove', (ev) => {
        if (dragging) setTime(tOf(ev));
        else { state.hover = Math.min(Math.max(tOf(ev), state.view[0]), state.view[1]); redrawCursors(); }
      });
      el.addEventListener('pointerup', () => { dragging = false; });
      el.addEventListener('pointerleave', () => { state.hover = null; redrawCursors(); });
      el.addEventListener('wheel', (ev) => {
        ev.preventDefault();
        const c = tOf(ev), [a, b] = state.view, f = ev.deltaY > 0 ? 1.25 : 0.8;
        let na = c - (c - a) * f, nb = c + (b - c) * f;
        const minSpan = N > 1 ? 4 * (T[1] - T[0]) : 1;
        if (nb - na < minSpan) return;
        na = Math.max(t0, na); nb = Math.min(t1, nb);
        state.view = [na, nb];
        redrawPlots();
      }, { passive: false });
      el.addEventListener('dblclick', () => { state.view = [t0, t1]; redrawPlots(); });
    }
  }

  function redrawPlots() { for (const p of plots) p.draw(); }
  function redrawCursors() { for (const p of plots) p.drawCursor(); }

  function initPlots() {
    for (const spec of data.plots) plots.push(new Plot(spec));
    const resize = () => { for (const p of plots) p.resize(); };
    new ResizeObserver(resize).observe($('plots'));
    resize();
    onTime((t) => {
      // keep the cursor inside a zoomed view while playing
      const [a, b] = state.view;
      if (state.playing && (t < a || t > b)) {
        const span = b - a, start = Math.max(t0, Math.min(t, t1 - span));
        state.view = [start, start + span];
        redrawPlots();
      } else redrawCursors();
      $('plots').dataset.cursorT = t.toFixed(4);
    });
  }

  // --------------------------------------------------------------- controls
  let lastWall = null;

  function play() {
    if (N < 2) return;
    if (state.t >= t1) setTime(t0);
    state.playing = true;
    $('play').textContent = 'Pause';
    lastWall = null;
    requestAnimationFrame(tick);
  }

  function pause() {
    state.playing = false;
    $('play').textContent = 'Play';
  }

  function tick() {
    if (!state.playing) return;
    // the page's clock, not the frame's time stamp: under a headless browser's virtual time it is the
    // virtual clock, so a test of playing does not depend on how fast the machine draws
    const now = performance.now();
    if (lastWall !== null) {
      const t = state.t + (now - lastWall) / 1000 * state.speed;
      setTime(t);
      if (t >= t1) { pause(); return; }
    }
    lastWall = now;
    requestAnimationFrame(tick);
  }

  function initControls() {
    const scrub = $('scrub');
    scrub.min = String(t0); scrub.max = String(t1);
    scrub.step = N > 1 ? String((t1 - t0) / (N - 1)) : '1';
    scrub.addEventListener('input', () => { pause(); setTime(Number(scrub.value), { fromSlider: true }); });
    $('play').addEventListener('click', () => (state.playing ? pause() : play()));
    const speed = $('speed');
    speed.addEventListener('change', () => { state.speed = Number(speed.value); });
    $('camera').addEventListener('change', () => { state.follow = $('camera').value === 'follow'; if (scene3d) scene3d.recenter(); });
    $('reset').addEventListener('click', () => { if (scene3d) scene3d.resetView(); });
    $('trail').addEventListener('change', () => { state.trail = $('trail').checked; setTime(state.t); });
    document.addEventListener('keydown', (ev) => {
      if (ev.target instanceof HTMLInputElement || ev.target instanceof HTMLSelectElement) return;
      if (ev.key === ' ') { ev.preventDefault(); state.playing ? pause() : play(); }
      const step = N > 1 ? T[1] - T[0] : 0;
      if (ev.key === 'ArrowRight') { pause(); setTime(state.t + step); }
      if (ev.key === 'ArrowLeft') { pause(); setTime(state.t - step); }
    });
    if (N < 2) { $('play').disabled = true; scrub.disabled = true; }
  }

  // #t=12.5 (time, s), &speed=2, &camera=follow, &play=1: a link or a screenshot of a given moment
  function applyFragment() {
    const params = new URLSearchParams(location.hash.replace(/^#/, ''));
    if (params.has('speed')) {
      const s = Number(params.get('speed'));
      if (s >= 0.1 && s <= 10) { state.speed = s; $('speed').value = String(s); if ($('speed').value !== String(s)) addSpeed(s); }
    }
    if (params.has('camera')) {
      $('camera').value = params.get('camera') === 'follow' ? 'follow' : 'orbit';
      state.follow = $('camera').value === 'follow';
    }
    const t = params.has('t') ? Number(params.get('t')) : t0;
    pause();
    setTime(Number.isFinite(t) ? t : t0);
    if (params.get('play') === '1') play();
  }

  function addSpeed(s) {
    const o = document.createElement('option');
    o.value = String(s); o.textContent = `${s}x`;
    $('speed').appendChild(o); $('speed').value = String(s);
  }

  // --------------------------------------------------------------- 3D
  let scene3d = null;

  function build3D(THREE, OrbitControls) {
    const geo = data.geometry;
    const L = geo.scale;
    const host = $('scene');
    const renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
    renderer.setPixelRatio(window.devicePixelRatio || 1);
    host.appendChild(renderer.domElement);
    const scene = new THREE.Scene();
    scene.background = new THREE.Color(geo.colors.background);
    const camera = new THREE.PerspectiveCamera(40, 1, 0.01, 500);
    camera.up.set(0, 0, 1);
    scene.add(new THREE.HemisphereLight(0xffffff, 0x8899aa, 2.2));
    const sun = new THREE.DirectionalLight(0xffffff, 1.6);
    sun.position.set(3, -2, 6);
    scene.add(sun);

    // ground grid in the world x-y plane (GridHelper lies in x-z) and the world axes at the origin
    const grid = new THREE.GridHelper(geo.grid.size, geo.grid.divisions, 0x9aa5b1, 0xcfd6de);
    grid.rotation.x = Math.PI / 2;
    grid.position.set(geo.grid.center[0], geo.grid.center[1], 0);
    scene.add(grid);
    scene.add(triad(THREE, geo.world_axes, 0.012 * geo.world_axes / 0.5, 1));

    const mat = (color, extra = {}) => new THREE.MeshStandardMaterial({ color, roughness: 0.55, metalness: 0.1, ...extra });
    // a cylinder from a to b (local coordinates)
    function rod(a, b, r, material) {
      const A = new THREE.Vector3(...a), B = new THREE.Vector3(...b), d = B.clone().sub(A);
      const len = d.length();
      const m = new THREE.Mesh(new THREE.CylinderGeometry(r, r, Math.max(len, 1e-6), 20), material);
      m.position.copy(A).add(B).multiplyScalar(0.5);
      if (len > 0) m.quaternion.setFromUnitVectors(new THREE.Vector3(0, 1, 0), d.normalize());
      return m;
    }

    // base: a body drawn to the arm's scale (the model gives no base geometry), its mast to the first joint
    // the URDF's visual meshes (decimated, int16 positions on each mesh's box): BufferGeometry, flat shaded
    const meshItems = (geo.meshes && geo.meshes.items) || [];
    function visual(item) {
      const raw = typed(item.positions, Int16Array), pos = new Float32Array(raw.length);
      for (let i = 0; i < raw.length; i++) pos[i] = item.offset[i % 3] + item.step[i % 3] * raw[i];
      const g = new THREE.BufferGeometry();
      g.setAttribute('position', new THREE.BufferAttribute(pos, 3));
      g.setIndex(new THREE.BufferAttribute(typed(item.index, item.index_type === 'uint16' ? Uint16Array : Uint32Array), 1));
      g.computeBoundingSphere();
      const m = new THREE.Mesh(g, mat(item.color, { flatShading: true, side: THREE.DoubleSide }));
      m.position.set(...item.p);
      m.quaternion.set(...item.q);
      return m;
    }
    const meshesOf = (frame) => meshItems.filter((it) => it.frame === frame).map(visual);
    root.dataset.meshes = String(meshItems.length);

    const base = new THREE.Group();
    const baseMeshes = meshesOf('base');
    // without a mesh of the base: a body and one strut per rotor (or arm), drawn from the kinematics
    if (baseMeshes.length) baseMeshes.forEach((m) => base.add(m));
    else {
      base.add(new THREE.Mesh(new THREE.BoxGeometry(...geo.base.size), mat(geo.colors.base)));
      for (const [a, b] of geo.base.struts) base.add(rod(a, b, geo.base.strut_radius, mat(geo.colors.base)));
    }
    // rotors: a disc normal to its axis, coloured by its thrust (blue at its minimum, red at its maximum),
    // and an arrow along the axis as long as the thrust (the hover share of the total at hover_length)
    const Y = new THREE.Vector3(0, 1, 0);
    const rotors = geo.base.pads.map((r) => {
      const axis = new THREE.Vector3(...r.axis).normalize();
      const material = mat(geo.colors.base_dark, { transparent: true, opacity: 0.85 });
      const disc = new THREE.Mesh(new THREE.CylinderGeometry(geo.base.pad_radius, geo.base.pad_radius, 0.012 * L, 32), material);
      disc.position.set(...r.position);
      disc.quaternion.setFromUnitVectors(Y, axis);
      base.add(disc);
      const arrow = new THREE.ArrowHelper(axis, new THREE.Vector3(...r.position), geo.thrust.hover_length, geo.colors.thrust);
      base.add(arrow);
      return { ...r, disc, arrow, material };
    });
    const rotorHover = rotors.length ? geo.thrust.hover / rotors.length : 1;
    const cold = new THREE.Color(0x2563eb), hot = new THREE.Color(0xdc2626);
    if (geo.mount && !baseMeshes.length) base.add(rod([0, 0, 0], geo.mount, geo.link_radius * 0.8, mat(geo.colors.joint)));
    scene.add(base);
    // thrust along +z_B, its length proportional to the command (hover thrust = geo.thrust.hover_length)
    const thrustArrow = new THREE.ArrowHelper(new THREE.Vector3(0, 0, 1), new THREE.Vector3(0, 0, geo.base.size[2] / 2),
      geo.thrust.hover_length, geo.colors.thrust, 0.18 * geo.thrust.hover_length, 0.08 * geo.thrust.hover_length);
    base.add(thrustArrow);
    thrustArrow.visible = !!F.thrust && !(F.rotor_thrust && rotors.length);

    // links: each posed by its child frame; a rod to the next joint (or the end effector) and the joint itself
    const links = geo.links.map((lk, i) => {
      const g = new THREE.Group();
      const own = meshesOf(i);
      if (own.length) own.forEach((m) => g.add(m));
      else g.add(rod([0, 0, 0], lk.end, geo.link_radius, mat(geo.colors.link)));
      const ax = lk.axis, jl = geo.joint_length;
      if (lk.type === 'revolute') {
        g.add(rod(ax.map((v) => -v * jl / 2), ax.map((v) => v * jl / 2), geo.joint_radius, mat(geo.colors.joint)));
      } else {
        const box = new THREE.Mesh(new THREE.BoxGeometry(2 * geo.joint_radius, 2 * geo.joint_radius, 2 * geo.joint_radius),
          mat(geo.colors.joint));
        g.add(box);
      }
      scene.add(g);
      return g;
    });

    const ee = triad(THREE, geo.ee_axes, geo.link_radius * 0.45, 1);
    scene.add(ee);
    const target = triad(THREE, geo.ee_axes * 1.25, geo.link_radius * 0.3, 0.45);
    const ball = new THREE.Mesh(new THREE.SphereGeometry(geo.ee_axes * 0.22, 20, 14),
      new THREE.MeshBasicMaterial({ color: geo.colors.target, wireframe: true, transparent: true, opacity: 0.8 }));
    target.add(ball);
    if (data.target) {  // a run directory of an older version may not say
      target.position.set(...data.target.p);
      target.quaternion.set(...data.target.q);
      scene.add(target);
    }

    // trails: the whole path in one buffer, drawn up to the current frame
    function trail(P, color, opacity) {
      const g = new THREE.BufferGeometry();
      g.setAttribute('position', new THREE.BufferAttribute(P, 3));
      const line = new THREE.Line(g, new THREE.LineBasicMaterial({ color, transparent: opacity < 1, opacity }));
      line.frustumCulled = false;
      scene.add(line);
      return line;
    }
    const eeTrail = trail(cleanPath(F.ee_p), geo.colors.trail, 1);
    const baseTrail = trail(cleanPath(F.base_p), geo.colors.base_trail, 0.7);

    const controls = new OrbitControls(camera, renderer.domElement);
    controls.enableDamping = false;
    const home = geo.view;
    function resetView() {
      camera.position.set(...home.camera);
      controls.target.set(...home.target);
      controls.update();
      lastBase = null;
      pose(state.t);
    }

    const q = new THREE.Quaternion(), qa = new THREE.Quaternion(), qb = new THREE.Quaternion();
    const v = new THREE.Vector3();
    let lastBase = null;
    function at(P, Q, i, count, k, a, obj) {
      // pose obj from frame k (and k+1 by fraction a) of the flat arrays P (3 per item) and Q (4 per item)
      const p0 = 3 * (k * count + i), q0 = 4 * (k * count + i);
      const k1 = a > 0 && k + 1 < N ? k + 1 : k;
      const p1 = 3 * (k1 * count + i), q1 = 4 * (k1 * count + i);
      obj.position.set(P[p0] + a * (P[p1] - P[p0]), P[p0 + 1] + a * (P[p1 + 1] - P[p0 + 1]), P[p0 + 2] + a * (P[p1 + 2] - P[p0 + 2]));
      qa.set(Q[q0], Q[q0 + 1], Q[q0 + 2], Q[q0 + 3]);
      qb.set(Q[q1], Q[q1 + 1], Q[q1 + 2], Q[q1 + 3]);
      obj.quaternion.slerpQuaternions(qa, qb, a);
      const finite = Number.isFinite(obj.position.x + obj.position.y + obj.position.z) && Number.isFinite(obj.quaternion.w);
      obj.visible = finite;
      return finite;
    }

    function pose(t) {
      if (N === 0) { render(); return; }
      const [k, a] = locate(t);
      const ok = at(F.base_p, F.base_q, 0, 1, k, a, base);
      links.forEach((g, i) => at(F.link_p, F.link_q, i, nl, k, a, g));
      at(F.ee_p, F.ee_q, 0, 1, k, a, ee);
      if (F.rotor_thrust && rotors.length) {
        const nr = rotors.length, k1 = a > 0 && k + 1 < N ? k + 1 : k;
        rotors.forEach((r, i) => {
          const f = F.rotor_thrust[k * nr + i] + a * (F.rotor_thrust[k1 * nr + i] - F.rotor_thrust[k * nr + i]);
          const ok = Number.isFinite(f);
          r.arrow.visible = ok && f > 0;
          if (r.arrow.visible) {
            const len = 0.5 * geo.thrust.hover_length * f / rotorHover;
            r.arrow.setLength(len, 0.2 * Math.min(len, geo.thrust.hover_length), 0.09 * Math.min(len, geo.thrust.hover_length));
          }
          const x = ok ? Math.min(Math.max((f - r.thrust_min) / (r.thrust_max - r.thrust_min), 0), 1) : 0;
          r.material.color.copy(cold).lerp(hot, x);
        });
      } else if (F.thrust) {
        const th = F.thrust[k] + (a > 0 && k + 1 < N ? a * (F.thrust[k + 1] - F.thrust[k]) : 0);
        const len = Math.max(1e-4, geo.thrust.hover_length * th / geo.thrust.hover);
        thrustArrow.visible = Number.isFinite(len);
        if (thrustArrow.visible) thrustArrow.setLength(len, 0.18 * geo.thrust.hover_length, 0.08 * geo.thrust.hover_length);
      }
      const upto = Math.min(N, k + 1 + (a > 0 ? 1 : 0));
      eeTrail.geometry.setDrawRange(0, state.trail ? upto : 0);
      baseTrail.geometry.setDrawRange(0, state.trail ? upto : 0);
      if (state.follow && ok) {
        v.copy(base.position);
        if (lastBase) {
          const d = v.clone().sub(lastBase);
          camera.position.add(d); controls.target.add(d); controls.update();
        }
        lastBase = v.clone();
      } else lastBase = null;
      $('diverged').hidden = ok;
      render();
    }

    function render() { renderer.render(scene, camera); root.dataset.frames3d = String((Number(root.dataset.frames3d) || 0) + 1); }

    function resize() {
      const w = Math.max(1, host.clientWidth), h = Math.max(1, host.clientHeight);
      renderer.setSize(w, h, false);
      renderer.domElement.style.width = w + 'px'; renderer.domElement.style.height = h + 'px';
      // a narrow view keeps the horizontal field of a 40 deg view at aspect 1.2
      camera.aspect = w / h;
      camera.fov = camera.aspect >= 1.2 ? 40 : 2 * Math.atan(Math.tan(Math.PI / 9) * 1.2 / camera.aspect) * 180 / Math.PI;
      camera.updateProjectionMatrix();
      render();
    }
    new ResizeObserver(resize).observe(host);
    controls.addEventListener('change', render);

    function recenter() {
      if (!state.follow || N === 0) return;
      const [k] = locate(state.t);
      const c = new THREE.Vector3(F.base_p[3 * k], F.base_p[3 * k + 1], F.base_p[3 * k + 2]);
      if (!Number.isFinite(c.x + c.y + c.z)) return;
      const d = c.clone().sub(controls.target);
      camera.position.add(d); controls.target.copy(c); controls.update();
      lastBase = c;
      render();
    }

    resetView();
    resize();
    return { pose, resetView, recenter, render };
  }

  // axes of a frame: x red, y green, z blue, as rods of the given length and radius
  function triad(THREE, length, radius, opacity) {
    const g = new THREE.Group();
    const colors = [0xd62728, 0x2ca02c, 0x1f77b4];
    for (let i = 0; i < 3; i++) {
      const m = new THREE.MeshBasicMaterial({ color: colors[i], transparent: opacity < 1, opacity });
      const rod = new THREE.Mesh(new THREE.CylinderGeometry(radius, radius, length, 10), m);
      const dir = new THREE.Vector3(i === 0 ? 1 : 0, i === 1 ? 1 : 0, i === 2 ? 1 : 0);
      rod.quaternion.setFromUnitVectors(new THREE.Vector3(0, 1, 0), dir);
      rod.position.copy(dir).multiplyScalar(length / 2);
      g.add(rod);
    }
    return g;
  }

  // a path for a line: non-finite points (a diverged run's last rows) repeat the last finite one
  function cleanPath(P) {
    const out = new Float32Array(P.length);
    let last = [0, 0, 0];
    for (let i = 0; i < P.length; i += 3) {
      if (Number.isFinite(P[i] + P[i + 1] + P[i + 2])) last = [P[i], P[i + 1], P[i + 2]];
      out[i] = last[0]; out[i + 1] = last[1]; out[i + 2] = last[2];
    }
    return out;
  }

  // three.js is inlined as text (script type="text/plain"): each file becomes a blob: module, its
  // import of the next one rewritten to that module's blob: URL.  No file or network is read.
  async function loadThree() {
    const text = (id) => $(id).textContent;
    const url = (source) => URL.createObjectURL(new Blob([source], { type: 'text/javascript' }));
    const core = url(text('three-core'));
    const three = url(text('three-module').split('"./three.core.min.js"').join(JSON.stringify(core)));
    const orbit = url(text('three-orbit').replace(/from\s*['"]three['"]/g, 'from ' + JSON.stringify(three)));
    const THREE = await import(three);
    const { OrbitControls } = await import(orbit);
    return [THREE, OrbitControls];
  }

  // --------------------------------------------------------------- start
  async function main() {
    fillSummary();
    initControls();
    initPlots();
    if (N === 0) $('empty').hidden = false;
    window.addEventListener('hashchange', applyFragment);
    applyFragment();
    try {
      const [THREE, OrbitControls] = await loadThree();
      scene3d = build3D(THREE, OrbitControls);
      onTime((t) => scene3d.pose(t));
      scene3d.pose(state.t);
      root.dataset.status = 'ready';
    } catch (err) {
      $('scene').textContent = '3D view unavailable: ' + err;
      root.dataset.status = 'error';
      console.error('replay: 3D view failed:', err);
    }
  }

  main().catch((err) => { root.dataset.status = 'error'; console.error('replay:', err); });
})();
