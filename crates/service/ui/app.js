// The page of `clearance serve` (GET /ui): environments, one environment's scene with the
// model's answers under sliders, C-space slices and planned paths. Plain JavaScript, no
// dependencies; every number shown comes from the server (/v1 and /ui/api).
'use strict';

(() => {
  const TOKEN_KEY = 'clearance.token';
  const $ = (id) => document.getElementById(id);

  // ---------------------------------------------------------------- requests

  const app = {
    config: null,
    token: sessionStorage.getItem(TOKEN_KEY),
    environments: [],
    current: null, // {name, state, scene, view}
  };

  class ApiError extends Error {
    constructor(status, code, message) {
      super(message);
      this.status = status;
      this.code = code;
    }
  }

  async function request(method, path, body, signal) {
    const headers = { accept: 'application/json' };
    if (app.token) headers.authorization = `Bearer ${app.token}`;
    if (body !== undefined) headers['content-type'] = 'application/json';
    const response = await fetch(path, {
      method,
      headers,
      body: body === undefined ? undefined : JSON.stringify(body),
      signal,
      cache: 'no-store',
    });
    const text = await response.text();
    let json = null;
    try {
      json = text ? JSON.parse(text) : null;
    } catch (_) {
      json = null;
    }
    if (!response.ok) {
      const error = json && json.error ? json.error : { code: 'http_' + response.status, message: text };
      if (response.status === 401) askForToken('The token was refused: ' + error.message);
      throw new ApiError(response.status, error.code, error.message);
    }
    return json;
  }

  const envPath = (name, tail) => `/v1/environments/${encodeURIComponent(name)}${tail || ''}`;
  const uiPath = (name, tail) => `/ui/api/environments/${encodeURIComponent(name)}${tail}`;

  /** One query over any number of configurations, split at the server's max_batch. */
  async function query(name, configurations, options, signal) {
    const max = (app.config && app.config.max_batch) || 10000;
    const out = { distance: [], std: [], lower_bound: [], source: [], model_version: null };
    for (let i = 0; i < configurations.length; i += max) {
      const body = Object.assign({ configurations: configurations.slice(i, i + max) }, options);
      const a = await request('POST', envPath(name, '/query'), body, signal);
      out.distance.push(...a.distance);
      out.std.push(...a.std);
      out.lower_bound.push(...a.lower_bound);
      out.source.push(...a.source);
      out.model_version = a.model_version;
    }
    return out;
  }

  async function poses(name, configurations, signal) {
    const max = (app.config && app.config.max_batch) || 10000;
    const out = [];
    for (let i = 0; i < configurations.length; i += max) {
      const a = await request('POST', uiPath(name, '/pose'),
        { configurations: configurations.slice(i, i + max) }, signal);
      out.push(...a.poses);
    }
    return out;
  }

  // ---------------------------------------------------------------- small helpers

  function el(tag, attrs, ...children) {
    const node = document.createElement(tag);
    for (const [k, v] of Object.entries(attrs || {})) {
      if (k === 'class') node.className = v;
      else if (k === 'text') node.textContent = v;
      else if (k.startsWith('on')) node.addEventListener(k.slice(2), v);
      else node.setAttribute(k, v);
    }
    for (const c of children) node.append(c);
    return node;
  }

  function fmt(x, digits = 4) {
    if (x === null || x === undefined) return '—';
    if (typeof x !== 'number') return String(x);
    if (!Number.isFinite(x)) return x > 0 ? '∞' : '−∞';
    return x.toFixed(digits);
  }

  /** Sets a readout cell: the rounded text, the full value in data-value. */
  function readout(id, value, digits) {
    const cell = $(id);
    cell.textContent = fmt(value, digits);
    if (typeof value === 'number') cell.dataset.value = String(value);
    else delete cell.dataset.value;
  }

  let statusTimer = null;
  function status(text, kind) {
    const s = $('status');
    s.textContent = text || '';
    s.className = kind || '';
    clearTimeout(statusTimer);
    if (text && kind !== 'error' && kind !== 'busy') statusTimer = setTimeout(() => status(''), 4000);
  }

  function showError(what, e) {
    if (e && e.name === 'AbortError') return;
    const code = e && e.code ? ` (${e.code})` : '';
    status(`${what}: ${e && e.message ? e.message : e}${code}`, 'error');
  }

  function setupCanvas(canvas, cssWidth, cssHeight) {
    const ratio = window.devicePixelRatio || 1;
    canvas.style.width = cssWidth + 'px';
    canvas.style.height = cssHeight + 'px';
    canvas.width = Math.round(cssWidth * ratio);
    canvas.height = Math.round(cssHeight * ratio);
    const ctx = canvas.getContext('2d');
    ctx.setTransform(ratio, 0, 0, ratio, 0, 0);
    return ctx;
  }

  const lerp = (a, b, s) => a.map((x, i) => x + s * (b[i] - x));

  /** A configuration from "a, b, c" text. */
  function parseConfiguration(text, dof) {
    const parts = text.split(/[\s,]+/).filter((p) => p.length);
    const q = parts.map(Number);
    if (q.length !== dof || q.some((x) => !Number.isFinite(x))) {
      throw new Error(`expected ${dof} numbers separated by commas, got "${text}"`);
    }
    return q;
  }

  const formatConfiguration = (q) => q.map((x) => +x.toFixed(4)).join(', ');

  // ---------------------------------------------------------------- colours

  // a diverging map: red below zero, white at zero, blue above (cool-warm)
  const NEGATIVE = [180, 4, 38];
  const ZERO = [247, 247, 247];
  const POSITIVE = [59, 76, 192];

  function diverging(value, scale) {
    const t = Math.max(-1, Math.min(1, value / scale));
    const [from, to, s] = t < 0 ? [ZERO, NEGATIVE, -t] : [ZERO, POSITIVE, t];
    const k = Math.sqrt(s);
    return [0, 1, 2].map((i) => Math.round(from[i] + k * (to[i] - from[i])));
  }

  // ---------------------------------------------------------------- token

  function askForToken(message) {
    sessionStorage.removeItem(TOKEN_KEY);
    app.token = null;
    $('app').hidden = true;
    $('token-panel').hidden = false;
    $('forget-token').hidden = true;
    $('token-error').textContent = message || '';
    $('token-input').focus();
  }

  $('token-form').addEventListener('submit', async (event) => {
    event.preventDefault();
    app.token = $('token-input').value.trim();
    $('token-input').value = '';
    try {
      await request('GET', '/v1/environments');
    } catch (e) {
      if (e.status !== 401) $('token-error').textContent = e.message;
      return;
    }
    sessionStorage.setItem(TOKEN_KEY, app.token);
    $('token-panel').hidden = true;
    start();
  });

  $('forget-token').addEventListener('click', () => askForToken('Token forgotten.'));

  // ---------------------------------------------------------------- environments

  function statusOf(e) {
    if (e.training && e.training.error) return 'replacement failed';
    if (e.training) return e.status === 'ready' ? 'ready (retraining)' : 'training';
    return e.status || 'ready';
  }

  async function loadEnvironments() {
    const list = await request('GET', '/v1/environments');
    const rows = [];
    for (const e of list.environments) rows.push({ name: e.name, state: e, ready: true });
    for (const t of list.training || []) rows.push({ name: t.name, state: t, ready: false });
    for (const q of list.quarantined || []) rows.push({ name: q.name, state: q, ready: false });
    rows.sort((a, b) => a.name.localeCompare(b.name));
    app.environments = rows;
    renderEnvironments();
    return rows;
  }

  function renderEnvironments() {
    const body = $('env-table').tBodies[0];
    body.replaceChildren();
    for (const row of app.environments) {
      const s = row.state;
      const link = el('a', { href: '#env=' + encodeURIComponent(row.name), text: row.name });
      const tr = el('tr', { 'data-name': row.name },
        el('td', {}, link),
        el('td', { text: s.kind || '' }),
        el('td', { class: 'num', text: s.model_version !== undefined ? String(s.model_version) : '' }),
        el('td', { class: 'num', text: s.samples !== undefined ? String(s.samples) : '' }),
        el('td', { class: 'state-' + (s.status || 'ready'), text: statusOf(s) }));
      if (s.reason) tr.title = s.reason;
      if (app.current && app.current.name === row.name) tr.setAttribute('aria-current', 'true');
      body.append(tr);
    }
    $('env-empty').hidden = app.environments.length > 0;
  }

  function selectedName() {
    const m = /(?:^|&)env=([^&]*)/.exec(location.hash.slice(1));
    return m ? decodeURIComponent(m[1]) : null;
  }

  function facts(dl, items) {
    dl.replaceChildren();
    for (const [k, v] of items) {
      if (v === undefined || v === null || v === '') continue;
      dl.append(el('div', {}, el('dt', { text: k }), el('dd', { text: String(v) })));
    }
  }

  function renderFacts(s) {
    const h = s.hyperparameters;
    const f = s.field;
    const a = s.audit;
    facts($('env-facts'), [
      ['kind', s.kind + (s.kernel ? ` (${s.kernel} kernel)` : '')],
      ['status', statusOf(s)],
      ['model version', s.model_version],
      ['samples', s.samples + (s.samples_from_queries ? ` (${s.samples_from_queries} learned from queries)` : '') +
        ` of at most ${s.max_samples}`],
      ['joints', s.dof],
      ['sensor', s.oracle],
      ['calibrated', s.calibrated ? 'yes' : 'no'],
      ['hyperparameters', h && `γ ${fmt(h.gamma, 3)} · amplitude ${fmt(h.amplitude, 3)} · noise ${fmt(h.noise_std, 4)} · mean ${fmt(h.mean, 3)}`],
      ['field', f && `resolution ${fmt(f.resolution, 3)} · smoothing ${f.smoothing.toExponential(2)} (${f.smoothing_source}) · ${f.calibration_residuals} calibration residuals`],
      ['audit', a && `${a.audited} audited · ${a.called_clear_but_below} called clear but below · rate ≤ ${fmt(a.rate_upper_95, 4)} (95%)`],
      ['updated', s.updated_at],
      ['training', s.training && (s.training.error ? `failed: ${s.training.error.message}` : `since ${s.training.accepted_at}`)],
    ]);
  }

  async function openEnvironment(name) {
    const row = app.environments.find((r) => r.name === name);
    $('env-none').hidden = !!row;
    $('env-body').hidden = !row;
    if (!row) {
      app.current = null;
      if (name) status(`no environment ${name}`, 'error');
      return;
    }
    if (!row.ready) {
      app.current = null;
      $('env-none').hidden = false;
      $('env-body').hidden = true;
      $('env-none').textContent = `${name}: ${statusOf(row.state)}${row.state.reason ? ' — ' + row.state.reason : ''}`;
      renderEnvironments();
      return;
    }
    const [state, scene] = await Promise.all([
      request('GET', envPath(name)),
      request('GET', uiPath(name, '/scene')),
    ]);
    if (app.current && app.current.plan) app.current.plan.stop();
    const previous = app.current && app.current.name === name ? app.current.q : null;
    app.current = { name, state, scene, q: previous || initialConfiguration(scene), plan: null };
    $('env-title').textContent = name;
    renderFacts(state);
    renderEnvironments();
    app.current.view = makeSceneView($('scene-view'), scene);
    $('scene-caption').textContent = caption(scene);
    buildSliders(scene);
    buildSliceControls(scene);
    $('plan-result').hidden = true;
    if (!$('plan-start').value || $('plan-start').dataset.env !== name) {
      $('plan-start').value = formatConfiguration(app.current.q);
      $('plan-goal').value = formatConfiguration(app.current.q);
      $('plan-start').dataset.env = name;
    }
    $('plan-mode').querySelector('option[value=exact]').disabled = !scene.exact;
    // the planner plans for planar arms only so far: the form says so instead of failing
    $('plan-unavailable').hidden = scene.plannable;
    for (const control of $('plan-form').elements) control.disabled = !scene.plannable;
    clearSlices();
    probe();
  }

  function caption(scene) {
    const s = scene.samples;
    const shown = s.tips.length < s.total ? `${s.tips.length} of ${s.total}` : `${s.total}`;
    const solid = scene.dimensions === 3
      ? `${scene.robot_shapes.length} collision shape(s) of the robot (the nearest one darker); `
      : '';
    return `${solid}${scene.obstacles.length} obstacle(s); dots: the end positions of ${shown} training samples, ` +
      'coloured by their distance labels (red near or in collision, blue far).' +
      (scene.exact ? ' Green: the nearest point and its normal (exact geometry).' : '') +
      (scene.dimensions === 3 ? ' Drag or arrow keys to orbit, wheel or +/− to zoom, 0 to reset.' : '');
  }

  function initialConfiguration(scene) {
    return scene.joint_limits.map(([lo, hi]) => Math.min(hi, Math.max(lo, 0)));
  }

  // ---------------------------------------------------------------- the scene

  function makeSceneView(container, scene) {
    container.replaceChildren();
    if (scene.dimensions === 3) return new SpatialView(container, scene);
    return new PlanarView(container, scene);
  }

  // ---------------------------------------------------------------- the scene in 3D

  const sub3 = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
  const dot3 = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
  const cross3 = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
  const unit3 = (a) => {
    const n = Math.hypot(a[0], a[1], a[2]) || 1;
    return [a[0] / n, a[1] / n, a[2] / n];
  };

  /** `v` rotated by the unit quaternion `[x, y, z, w]` and moved by `t`. */
  function place(q, t, v) {
    const [x, y, z, w] = q;
    // v + 2w (u x v) + 2 u x (u x v), u the quaternion's vector part
    const cx = y * v[2] - z * v[1];
    const cy = z * v[0] - x * v[2];
    const cz = x * v[1] - y * v[0];
    return [
      v[0] + 2 * (w * cx + y * cz - z * cy) + t[0],
      v[1] + 2 * (w * cy + z * cx - x * cz) + t[1],
      v[2] + 2 * (w * cz + x * cy - y * cx) + t[2],
    ];
  }

  const ROBOT = [240, 168, 48];
  const NEAREST = [222, 96, 32];
  const OBSTACLE = [134, 141, 154];
  const CLOUD = [92, 99, 112];

  /**
   * A robot given by URDF among solids on a canvas: the scene's surfaces (the server's
   * triangles of every collision shape and obstacle) in perspective, drawn far to near with flat
   * shading; the training samples' end positions as dots; the nearest pair's witness point and
   * normal. Drag (or the arrow keys, the view focused) orbits, the wheel (or + and -) zooms, 0
   * resets the view. The world's z is up, as in URDF.
   */
  class SpatialView {
    constructor(container, scene) {
      this.scene = scene;
      this.size = 460;
      this.canvas = el('canvas', {
        id: 'scene', role: 'img', tabindex: '0',
        'aria-label': 'the robot among the obstacles: drag or arrow keys to orbit, wheel or + and - to zoom, 0 to reset',
      });
      container.append(this.canvas);
      this.ctx = setupCanvas(this.canvas, this.size, this.size);
      this.solids = scene.obstacles.filter((o) => o.solid).map((o) => o.solid);
      this.clouds = scene.obstacles.filter((o) => o.points).map((o) => o.points);
      // framed on what is there (the obstacles, the samples' tips, the base), not on the
      // reach's bound, which holds every configuration
      const lo = [0, 0, 0];
      const hi = [0, 0, 0];
      const hold = (points) => {
        for (const p of points) {
          for (let k = 0; k < 3; k++) {
            lo[k] = Math.min(lo[k], p[k]);
            hi[k] = Math.max(hi[k], p[k]);
          }
        }
      };
      hold(scene.samples.tips);
      for (const o of this.solids) hold(o.vertices);
      for (const c of this.clouds) hold(c.positions);
      this.frame = [lo, hi];
      this.target = lo.map((v, i) => (v + hi[i]) / 2);
      this.radius = Math.max(1e-3, Math.hypot(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]) / 2);
      const s = scene.samples;
      this.tipScale = Math.max(0.1, ...s.distances.map(Math.abs)) / 2;
      this.pose = null;
      this.resetView();
      this.bind();
    }

    resetView() {
      this.yaw = -2.2;
      this.pitch = 0.55;
      this.distance = 2.8 * this.radius;
      this.draw();
    }

    orbit(dYaw, dPitch) {
      this.yaw += dYaw;
      this.pitch = Math.max(-1.5, Math.min(1.5, this.pitch + dPitch));
      this.draw();
    }

    zoom(factor) {
      this.distance = Math.max(0.2 * this.radius, Math.min(20 * this.radius, this.distance * factor));
      this.draw();
    }

    bind() {
      const c = this.canvas;
      let drag = null;
      c.addEventListener('pointerdown', (e) => {
        drag = [e.clientX, e.clientY];
        c.setPointerCapture(e.pointerId);
        c.focus();
      });
      c.addEventListener('pointermove', (e) => {
        if (!drag) return;
        const [x, y] = drag;
        drag = [e.clientX, e.clientY];
        this.orbit(-(e.clientX - x) * 0.01, (e.clientY - y) * 0.01);
      });
      const end = () => { drag = null; };
      c.addEventListener('pointerup', end);
      c.addEventListener('pointercancel', end);
      c.addEventListener('wheel', (e) => {
        e.preventDefault();
        this.zoom(Math.exp(Math.max(-1, Math.min(1, e.deltaY * 0.002))));
      }, { passive: false });
      c.addEventListener('keydown', (e) => {
        if (e.ctrlKey || e.metaKey || e.altKey) return;
        const step = e.shiftKey ? 0.4 : 0.1;
        const keys = {
          ArrowLeft: () => this.orbit(step, 0),
          ArrowRight: () => this.orbit(-step, 0),
          ArrowUp: () => this.orbit(0, step),
          ArrowDown: () => this.orbit(0, -step),
          '+': () => this.zoom(0.85),
          '=': () => this.zoom(0.85),
          '-': () => this.zoom(1 / 0.85),
          0: () => this.resetView(),
        };
        const act = keys[e.key];
        if (!act) return;
        e.preventDefault();
        act();
      });
    }

    setPose(pose) { this.pose = pose; this.draw(); }
    // the planner plans for planar arms only: nothing of a plan to draw
    setPlan() {}
    setFrame() {}

    /** The camera: the eye and its right, up and forward axes. */
    camera() {
      const cp = Math.cos(this.pitch);
      const dir = [cp * Math.cos(this.yaw), cp * Math.sin(this.yaw), Math.sin(this.pitch)];
      const eye = this.target.map((t, i) => t + this.distance * dir[i]);
      const forward = dir.map((d) => -d);
      const right = unit3(cross3(forward, [0, 0, 1]));
      const up = cross3(right, forward);
      const focal = (this.size / 2) / Math.tan((38 * Math.PI) / 360);
      return { eye, forward, right, up, focal };
    }

    /** `[x, y, depth]` on the canvas, or null behind the eye. */
    project(cam, p) {
      const d = sub3(p, cam.eye);
      const z = dot3(d, cam.forward);
      if (z <= 1e-6 * this.radius) return null;
      const k = cam.focal / z;
      return [this.size / 2 + k * dot3(d, cam.right), this.size / 2 - k * dot3(d, cam.up), z];
    }

    /** Pushes the triangles of one surface (world-frame vertices) onto `faces`. */
    addSurface(cam, faces, vertices, triangles, colour, light) {
      const projected = vertices.map((v) => this.project(cam, v));
      for (const [a, b, c] of triangles) {
        const pa = projected[a], pb = projected[b], pc = projected[c];
        if (!pa || !pb || !pc) continue;
        let n = unit3(cross3(sub3(vertices[b], vertices[a]), sub3(vertices[c], vertices[a])));
        if (dot3(n, sub3(cam.eye, vertices[a])) < 0) n = n.map((x) => -x);
        const shade = 0.42 + 0.58 * Math.max(0, dot3(n, light));
        const [r, g, bl] = colour.map((x) => Math.round(x * shade));
        faces.push({ depth: (pa[2] + pb[2] + pc[2]) / 3, points: [pa, pb, pc], fill: `rgb(${r},${g},${bl})` });
      }
    }

    draw() {
      const ctx = this.ctx;
      const size = this.size;
      ctx.fillStyle = '#fcfcfd';
      ctx.fillRect(0, 0, size, size);
      const cam = this.camera();
      // a light from over the viewer's left shoulder
      const light = unit3(cam.right.map((r, i) => -0.5 * r + 0.7 * cam.up[i] - cam.forward[i]));
      this.drawGround(ctx, cam);
      const items = [];
      for (const s of this.solids) this.addSurface(cam, items, s.vertices, s.triangles, OBSTACLE, light);
      const pose = this.pose;
      if (pose && pose.shapes && this.scene.robot_shapes) {
        const nearest = pose.closest ? pose.closest.shape : -1;
        this.scene.robot_shapes.forEach((shape, i) => {
          const at = pose.shapes[i];
          const world = shape.vertices.map((v) => place(at.orientation, at.position, v));
          this.addSurface(cam, items, world, shape.triangles, i === nearest ? NEAREST : ROBOT, light);
        });
      }
      for (const c of this.clouds) {
        for (const p of c.positions) {
          const q = this.project(cam, p);
          if (q) items.push({ depth: q[2], dot: q, r: Math.max(1.5, (c.radius * cam.focal) / q[2]), fill: `rgb(${CLOUD.join(',')})` });
        }
      }
      const s = this.scene.samples;
      s.tips.forEach((p, i) => {
        const q = this.project(cam, p);
        if (!q) return;
        const [r, g, b] = diverging(s.distances[i], this.tipScale);
        items.push({ depth: q[2], square: q, fill: `rgba(${r},${g},${b},0.6)` });
      });
      items.sort((a, b) => b.depth - a.depth);
      ctx.lineJoin = 'round';
      ctx.lineWidth = 0.6;
      for (const it of items) {
        ctx.fillStyle = it.fill;
        if (it.points) {
          const [a, b, c] = it.points;
          ctx.beginPath();
          ctx.moveTo(a[0], a[1]); ctx.lineTo(b[0], b[1]); ctx.lineTo(c[0], c[1]);
          ctx.closePath();
          ctx.fill();
          ctx.strokeStyle = it.fill;
          ctx.stroke();
        } else if (it.dot) {
          ctx.beginPath(); ctx.arc(it.dot[0], it.dot[1], it.r, 0, 2 * Math.PI); ctx.fill();
        } else {
          ctx.fillRect(it.square[0] - 1.5, it.square[1] - 1.5, 3, 3);
        }
      }
      const c = pose && pose.closest;
      if (c && c.point.length === 3) {
        const a = this.project(cam, c.point);
        const len = Math.max(0, Math.min(c.distance, 3 * this.radius));
        const b = this.project(cam, c.point.map((x, i) => x + c.normal[i] * len));
        if (a && b) {
          ctx.strokeStyle = '#0a8a3a';
          ctx.fillStyle = '#0a8a3a';
          ctx.lineWidth = 2.5;
          ctx.beginPath(); ctx.moveTo(a[0], a[1]); ctx.lineTo(b[0], b[1]); ctx.stroke();
          ctx.beginPath(); ctx.arc(a[0], a[1], 3.5, 0, 2 * Math.PI); ctx.fill();
          ctx.beginPath(); ctx.arc(b[0], b[1], 2.5, 0, 2 * Math.PI); ctx.fill();
        }
      }
      this.canvas.dataset.view = JSON.stringify({ yaw: this.yaw, pitch: this.pitch, distance: this.distance });
    }

    /** A grid on the plane z = 0 over the extent, and the world's axes at the origin. */
    drawGround(ctx, cam) {
      const [lo, hi] = this.frame;
      const span = Math.max(hi[0] - lo[0], hi[1] - lo[1]);
      const raw = span / 10;
      const step = [0.05, 0.1, 0.2, 0.25, 0.5, 1, 2, 5, 10].find((x) => x >= raw) || raw;
      const line = (p, q, colour, width) => {
        const a = this.project(cam, p);
        const b = this.project(cam, q);
        if (!a || !b) return;
        ctx.strokeStyle = colour;
        ctx.lineWidth = width;
        ctx.beginPath(); ctx.moveTo(a[0], a[1]); ctx.lineTo(b[0], b[1]); ctx.stroke();
      };
      const x0 = Math.floor(lo[0] / step) * step, x1 = Math.ceil(hi[0] / step) * step;
      const y0 = Math.floor(lo[1] / step) * step, y1 = Math.ceil(hi[1] / step) * step;
      for (let x = x0; x <= x1 + 1e-9; x += step) line([x, y0, 0], [x, y1, 0], '#e3e6eb', 1);
      for (let y = y0; y <= y1 + 1e-9; y += step) line([x0, y, 0], [x1, y, 0], '#e3e6eb', 1);
      // the world's axes, short and light (x red, y olive, z blue: green is the nearest pair's)
      const axis = 0.2 * this.radius;
      line([0, 0, 0], [axis, 0, 0], 'rgba(208,64,64,0.7)', 1.5);
      line([0, 0, 0], [0, axis, 0], 'rgba(150,150,40,0.8)', 1.5);
      line([0, 0, 0], [0, 0, axis], 'rgba(48,96,208,0.7)', 1.5);
    }
  }

  /** The planar scene on a canvas: obstacles and samples once, the arm and plan per frame. */
  class PlanarView {
    constructor(container, scene) {
      this.scene = scene;
      this.canvas = el('canvas', { id: 'scene', role: 'img', 'aria-label': 'the arm among the obstacles' });
      container.append(this.canvas);
      this.size = 460;
      this.ctx = setupCanvas(this.canvas, this.size, this.size);
      const [[x0, y0], [x1, y1]] = scene.extent;
      const span = Math.max(x1 - x0, y1 - y0) * 1.08 || 1;
      this.centre = [(x0 + x1) / 2, (y0 + y1) / 2];
      this.scale = this.size / span;
      this.pose = null;
      this.plan = null; // {tips, checks, violations}
      this.framePose = null;
      this.background = this.renderBackground();
      this.draw();
    }

    toCanvas([x, y]) {
      return [this.size / 2 + (x - this.centre[0]) * this.scale, this.size / 2 - (y - this.centre[1]) * this.scale];
    }

    polygon(ctx, points) {
      ctx.beginPath();
      points.forEach((p, i) => {
        const [x, y] = this.toCanvas(p);
        if (i === 0) ctx.moveTo(x, y);
        else ctx.lineTo(x, y);
      });
      ctx.closePath();
    }

    renderBackground() {
      const off = document.createElement('canvas');
      const ratio = window.devicePixelRatio || 1;
      off.width = this.size * ratio;
      off.height = this.size * ratio;
      const ctx = off.getContext('2d');
      ctx.setTransform(ratio, 0, 0, ratio, 0, 0);
      ctx.fillStyle = '#fcfcfd';
      ctx.fillRect(0, 0, this.size, this.size);
      // a grid at unit spacing and the base
      ctx.strokeStyle = '#eceef2';
      ctx.lineWidth = 1;
      const [[x0, y0], [x1, y1]] = this.scene.extent;
      for (let x = Math.floor(x0) - 1; x <= Math.ceil(x1) + 1; x++) {
        const [cx] = this.toCanvas([x, 0]);
        ctx.beginPath(); ctx.moveTo(cx, 0); ctx.lineTo(cx, this.size); ctx.stroke();
      }
      for (let y = Math.floor(y0) - 1; y <= Math.ceil(y1) + 1; y++) {
        const [, cy] = this.toCanvas([0, y]);
        ctx.beginPath(); ctx.moveTo(0, cy); ctx.lineTo(this.size, cy); ctx.stroke();
      }
      const s = this.scene.samples;
      const scale = Math.max(0.1, ...s.distances.map(Math.abs)) / 2;
      s.tips.forEach((p, i) => {
        const [r, g, b] = diverging(s.distances[i], scale);
        const [cx, cy] = this.toCanvas(p);
        ctx.fillStyle = `rgba(${r},${g},${b},0.55)`;
        ctx.fillRect(cx - 1.5, cy - 1.5, 3, 3);
      });
      for (const o of this.scene.obstacles) {
        if (!o.polygon) continue;
        this.polygon(ctx, o.polygon);
        ctx.fillStyle = '#5b6270';
        ctx.fill();
        ctx.strokeStyle = '#2d3138';
        ctx.stroke();
      }
      const [bx, by] = this.toCanvas([0, 0]);
      ctx.fillStyle = '#2d3138';
      ctx.fillRect(bx - 6, by - 6, 12, 12);
      return off;
    }

    setPose(pose) { this.pose = pose; this.draw(); }
    setPlan(plan) { this.plan = plan; this.framePose = null; this.draw(); }
    setFrame(pose) { this.framePose = pose; this.draw(); }

    drawArm(ctx, pose, fill, stroke) {
      for (const link of pose.links) {
        if (!link.polygon) continue;
        this.polygon(ctx, link.polygon);
        ctx.fillStyle = fill;
        ctx.fill();
        ctx.strokeStyle = stroke;
        ctx.lineWidth = 1.2;
        ctx.stroke();
      }
    }

    draw() {
      const ctx = this.ctx;
      ctx.clearRect(0, 0, this.size, this.size);
      ctx.drawImage(this.background, 0, 0, this.size, this.size);
      if (this.plan) this.drawPlan(ctx);
      if (this.pose) {
        const faded = this.framePose !== null;
        this.drawArm(ctx, this.pose, faded ? 'rgba(240,168,48,0.25)' : 'rgba(240,168,48,0.85)', faded ? 'rgba(150,90,0,0.4)' : '#8a5200');
        const c = this.pose.closest;
        if (c && !faded) {
          const [px, py] = this.toCanvas(c.point);
          const len = Math.max(0, Math.min(c.distance, 3));
          const [qx, qy] = this.toCanvas([c.point[0] + c.normal[0] * len, c.point[1] + c.normal[1] * len]);
          ctx.strokeStyle = '#0a8a3a';
          ctx.lineWidth = 2;
          ctx.beginPath(); ctx.moveTo(px, py); ctx.lineTo(qx, qy); ctx.stroke();
          ctx.fillStyle = '#0a8a3a';
          ctx.beginPath(); ctx.arc(px, py, 3.5, 0, 2 * Math.PI); ctx.fill();
        }
      }
      if (this.framePose) this.drawArm(ctx, this.framePose, 'rgba(60,110,200,0.85)', '#1d3f80');
    }

    drawPlan(ctx) {
      const { tips, checkTips, checks } = this.plan;
      ctx.strokeStyle = 'rgba(29,63,128,0.8)';
      ctx.lineWidth = 1.5;
      ctx.beginPath();
      tips.forEach((p, i) => {
        const [x, y] = this.toCanvas(p);
        if (i === 0) ctx.moveTo(x, y);
        else ctx.lineTo(x, y);
      });
      ctx.stroke();
      checkTips.forEach((p, i) => {
        const c = checks[i];
        const [x, y] = this.toCanvas(p);
        const failing = c.failing;
        ctx.fillStyle = failing ? '#c0161c' : c.source === 'sensor' ? '#e07b00' : '#2b62c4';
        const r = c.source === 'sensor' || failing ? 3 : 1.8;
        ctx.beginPath(); ctx.arc(x, y, r, 0, 2 * Math.PI); ctx.fill();
      });
    }
  }

  // ---------------------------------------------------------------- sliders and readouts

  function buildSliders(scene) {
    const box = $('sliders');
    box.replaceChildren();
    scene.joints.forEach((joint, i) => {
      const [lo, hi] = scene.joint_limits[i];
      const value = app.current.q[i];
      // the slider's steps start at its min: a min on the 0.01 grid keeps 0 reachable (the
      // number beside it takes any value within the limits)
      const range = el('input', {
        type: 'range', id: `joint-${i}`, min: Math.ceil(lo * 100) / 100, max: Math.floor(hi * 100) / 100,
        step: 0.01, value, 'aria-label': `joint ${joint} angle`,
      });
      const number = el('input', {
        type: 'number', id: `joint-${i}-value`, min: lo, max: hi, step: 0.01, value: value.toFixed(2),
        'aria-label': `joint ${joint} angle (number)`,
      });
      range.addEventListener('input', () => {
        app.current.q[i] = Number(range.value);
        showConfiguration();
        number.value = Number(range.value).toFixed(2);
        probe();
      });
      number.addEventListener('change', () => {
        const v = Math.min(hi, Math.max(lo, Number(number.value)));
        if (!Number.isFinite(v)) return;
        app.current.q[i] = v;
        range.value = v;
        showConfiguration();
        probe();
      });
      box.append(el('div', { class: 'slider' }, el('label', { for: `joint-${i}`, text: joint }), range, number));
    });
    showConfiguration();
  }

  /** The exact configuration the sliders stand for (they show it rounded to their steps). */
  function showConfiguration() {
    $('sliders').dataset.q = JSON.stringify(app.current.q);
  }

  function setConfiguration(q) {
    app.current.q = q.slice();
    q.forEach((v, i) => {
      $(`joint-${i}`).value = v;
      $(`joint-${i}-value`).value = v.toFixed(2);
    });
    showConfiguration();
    probe();
  }

  $('zero-joints').addEventListener('click', () => {
    if (app.current) setConfiguration(initialConfiguration(app.current.scene));
  });
  $('confidence').addEventListener('change', () => probe());
  $('threshold').addEventListener('change', () => probe());

  // one probe in flight at a time; a move during it asks again when it ends
  const probing = { busy: false, again: false };

  function probe() {
    if (!app.current) return;
    if (probing.busy) {
      probing.again = true;
      return;
    }
    probing.busy = true;
    probing.again = false;
    document.body.dataset.probe = 'busy';
    runProbe().catch((e) => showError('query', e)).finally(() => {
      probing.busy = false;
      if (probing.again) probe();
      else document.body.dataset.probe = 'idle';
    });
  }

  async function runProbe() {
    const { name, scene } = app.current;
    const q = app.current.q.slice();
    const confidence = Number($('confidence').value);
    const threshold = Number($('threshold').value);
    const [model, exact, pose] = await Promise.all([
      request('POST', envPath(name, '/query'), { configurations: [q], mode: 'model', confidence }),
      scene.exact ? request('POST', envPath(name, '/query'), { configurations: [q], mode: 'exact' }) : null,
      poses(name, [q]),
    ]);
    if (!app.current || app.current.name !== name) return;
    readout('out-distance', model.distance[0]);
    readout('out-std', model.std[0]);
    readout('out-lower', model.lower_bound[0]);
    if (exact) readout('out-exact', exact.distance[0]);
    else $('out-exact').textContent = '— (a remote sensor: no exact geometry)';
    const lower = model.lower_bound[0];
    const fromModel = lower >= threshold;
    const source = $('out-source');
    source.textContent = fromModel
      ? `model (bound ${fmt(lower, 3)} ≥ threshold ${threshold})`
      : `sensor (bound ${fmt(lower, 3)} < threshold ${threshold})`;
    source.dataset.value = fromModel ? 'model' : 'oracle';
    source.className = fromModel ? 'src-model' : 'src-oracle';
    readout('out-version', model.model_version, 0);
    document.body.dataset.probedAt = JSON.stringify(q);
    app.current.view.setPose(pose[0]);
    drawSliceCursors();
  }

  // ---------------------------------------------------------------- C-space slices

  function buildSliceControls(scene) {
    for (const [id, pick] of [['slice-x', 0], ['slice-y', 1]]) {
      const select = $(id);
      select.replaceChildren(...scene.joints.map((j, i) => el('option', { value: i, text: j })));
      select.value = String(Math.min(pick, scene.joints.length - 1));
    }
  }

  let slice = null; // the last slice: {x, y, n, ranges, mean, lower, truth, threshold}

  function clearSlices() {
    slice = null;
    for (const id of ['slice-mean', 'slice-lower', 'slice-truth']) {
      const ctx = setupCanvas($(id), 300, 300);
      ctx.fillStyle = '#f3f4f6';
      ctx.fillRect(0, 0, 300, 300);
    }
    $('slice-summary').textContent = '';
    $('slice-legend').replaceChildren();
  }

  $('slice-form').addEventListener('submit', (event) => {
    event.preventDefault();
    renderSlice().catch((e) => showError('slice', e));
  });

  async function renderSlice() {
    if (!app.current) return;
    const { name, scene } = app.current;
    const x = Number($('slice-x').value);
    const y = Number($('slice-y').value);
    const n = Number($('slice-n').value);
    if (x === y) throw new Error('choose two different joints');
    const ranges = [scene.joint_limits[x], scene.joint_limits[y]];
    const base = app.current.q.slice();
    const configurations = [];
    // row 0 at the top: the highest y value
    for (let r = 0; r < n; r++) {
      const vy = ranges[1][1] - ((r + 0.5) / n) * (ranges[1][1] - ranges[1][0]);
      for (let c = 0; c < n; c++) {
        const vx = ranges[0][0] + ((c + 0.5) / n) * (ranges[0][1] - ranges[0][0]);
        const q = base.slice();
        q[x] = vx;
        q[y] = vy;
        configurations.push(q);
      }
    }
    const confidence = Number($('confidence').value);
    const threshold = Number($('threshold').value);
    status(`slice: ${configurations.length} configurations…`, 'busy');
    document.body.dataset.slice = 'busy';
    const [model, exact] = await Promise.all([
      query(name, configurations, { mode: 'model', confidence }),
      scene.exact ? query(name, configurations, { mode: 'exact' }) : null,
    ]);
    slice = {
      x, y, n, ranges, threshold, base,
      mean: model.distance, lower: model.lower_bound, truth: exact ? exact.distance : null,
      version: model.model_version,
    };
    drawSlices();
    status(`slice of ${configurations.length} configurations from model version ${model.model_version}`);
    document.body.dataset.slice = 'done';
  }

  function drawSlices() {
    const s = slice;
    const all = s.mean.concat(s.lower, s.truth || []).filter(Number.isFinite);
    const scale = Math.max(1e-6, ...all.map(Math.abs)) / 1.5;
    heatMap($('slice-mean'), s.mean, s.n, scale, [[0, 'solid'], [s.threshold, 'dashed']]);
    heatMap($('slice-lower'), s.lower, s.n, scale, [[0, 'solid'], [s.threshold, 'dashed']]);
    const summary = [];
    if (s.truth) {
      $('slice-truth-caption').textContent = 'bound against the exact distance';
      const { wrong, conservative } = disagreement($('slice-truth'), s, scale);
      const cells = s.n * s.n;
      const pct = (k) => ((100 * k) / cells).toFixed(1);
      summary.push(`bound ≥ threshold where the exact distance is below it (the bound is wrong): ${wrong} of ${cells} cells (${pct(wrong)}%)`);
      summary.push(`bound below the threshold where the exact distance clears it (the sensor is asked without need): ${conservative} cells (${pct(conservative)}%)`);
      $('slice-summary').dataset.wrong = String(wrong);
      $('slice-summary').dataset.conservative = String(conservative);
    } else {
      $('slice-truth-caption').textContent = 'no exact geometry for a remote sensor';
      const ctx = setupCanvas($('slice-truth'), 300, 300);
      ctx.fillStyle = '#f3f4f6';
      ctx.fillRect(0, 0, 300, 300);
    }
    const lows = s.lower.filter((v) => v < s.threshold).length;
    summary.unshift(`threshold ${s.threshold}: the hybrid asks the sensor in ${lows} of ${s.n * s.n} cells`);
    $('slice-summary').replaceChildren(...summary.map((t) => el('span', { text: t })));
    legend(scale);
    drawSliceCursors();
  }

  function legend(scale) {
    const bar = el('canvas', { class: 'bar' });
    const ctx = setupCanvas(bar, 180, 10);
    for (let i = 0; i < 180; i++) {
      const [r, g, b] = diverging(scale * ((2 * i) / 179 - 1), scale);
      ctx.fillStyle = `rgb(${r},${g},${b})`;
      ctx.fillRect(i, 0, 1, 10);
    }
    $('slice-legend').replaceChildren(
      el('span', { text: fmt(-scale, 2) }), bar, el('span', { text: fmt(scale, 2) }),
      el('span', { class: 'key', text: '━ 0' }),
      el('span', { class: 'key', text: '╍ threshold' }),
      el('span', { class: 'swatch wrong', text: 'bound ≥ threshold, truth below' }),
      el('span', { class: 'swatch conservative', text: 'bound below, truth clears' }));
  }

  function heatMap(canvas, values, n, scale, levels) {
    const ctx = setupCanvas(canvas, 300, 300);
    const image = new ImageData(n, n);
    values.forEach((v, i) => {
      const [r, g, b] = Number.isFinite(v) ? diverging(v, scale) : [120, 120, 120];
      image.data.set([r, g, b, 255], 4 * i);
    });
    paintImage(ctx, image, n);
    for (const [level, style] of levels) contour(ctx, values, n, level, style);
  }

  function paintImage(ctx, image, n) {
    const off = document.createElement('canvas');
    off.width = n;
    off.height = n;
    off.getContext('2d').putImageData(image, 0, 0);
    ctx.imageSmoothingEnabled = false;
    ctx.drawImage(off, 0, 0, 300, 300);
  }

  /** Where the bound and the exact distance disagree about the threshold, over the truth. */
  function disagreement(canvas, s, scale) {
    const ctx = setupCanvas(canvas, 300, 300);
    const image = new ImageData(s.n, s.n);
    let wrong = 0;
    let conservative = 0;
    s.truth.forEach((t, i) => {
      const clearByBound = s.lower[i] >= s.threshold;
      const clearInTruth = t >= s.threshold;
      let rgb;
      if (clearByBound && !clearInTruth) {
        wrong++;
        rgb = [214, 0, 28];
      } else if (!clearByBound && clearInTruth) {
        conservative++;
        rgb = [250, 214, 120];
      } else {
        const [r, g, b] = diverging(t, scale);
        rgb = [r, g, b].map((v) => Math.round(0.35 * v + 0.65 * 236));
      }
      image.data.set([...rgb, 255], 4 * i);
    });
    paintImage(ctx, image, s.n);
    contour(ctx, s.truth, s.n, 0, 'solid');
    contour(ctx, s.truth, s.n, s.threshold, 'dashed');
    return { wrong, conservative };
  }

  /** The level set of a grid of cell values (marching squares between cell centres). */
  function contour(ctx, values, n, level, style) {
    const cell = 300 / n;
    const at = (r, c) => values[r * n + c] - level;
    const point = (r, c) => [(c + 0.5) * cell, (r + 0.5) * cell];
    const cut = (p, q, a, b) => {
      const t = a / (a - b);
      return [p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])];
    };
    ctx.save();
    ctx.strokeStyle = '#111';
    ctx.lineWidth = style === 'dashed' ? 1.2 : 1.6;
    ctx.setLineDash(style === 'dashed' ? [4, 3] : []);
    ctx.beginPath();
    for (let r = 0; r + 1 < n; r++) {
      for (let c = 0; c + 1 < n; c++) {
        const corners = [[r, c], [r, c + 1], [r + 1, c + 1], [r + 1, c]];
        const v = corners.map(([i, j]) => at(i, j));
        if (v.some((x) => !Number.isFinite(x))) continue;
        const crossings = [];
        for (let k = 0; k < 4; k++) {
          const a = v[k];
          const b = v[(k + 1) % 4];
          if ((a < 0) !== (b < 0)) {
            crossings.push(cut(point(...corners[k]), point(...corners[(k + 1) % 4]), a, b));
          }
        }
        for (let k = 0; k + 1 < crossings.length; k += 2) {
          ctx.moveTo(...crossings[k]);
          ctx.lineTo(...crossings[k + 1]);
        }
      }
    }
    ctx.stroke();
    ctx.restore();
  }

  /** The sliders' configuration as a cross on every slice drawn at its other joints. */
  function drawSliceCursors() {
    if (!slice || !app.current) return;
    const q = app.current.q;
    const same = q.every((v, i) => i === slice.x || i === slice.y || v === slice.base[i]);
    for (const id of ['slice-mean', 'slice-lower', 'slice-truth']) {
      const canvas = $(id);
      canvas.classList.toggle('stale', !same);
    }
    // redraw only the cursor layer: the maps are repainted cheaply from the stored values
    const sx = (q[slice.x] - slice.ranges[0][0]) / (slice.ranges[0][1] - slice.ranges[0][0]) * 300;
    const sy = (slice.ranges[1][1] - q[slice.y]) / (slice.ranges[1][1] - slice.ranges[1][0]) * 300;
    for (const id of ['slice-mean', 'slice-lower', 'slice-truth']) {
      const cursor = $(id).parentElement.querySelector('.cursor') || $(id).parentElement.appendChild(el('div', { class: 'cursor' }));
      cursor.style.left = sx + 'px';
      cursor.style.top = sy + 'px';
    }
  }

  for (const id of ['slice-mean', 'slice-lower', 'slice-truth']) {
    $(id).addEventListener('click', (event) => {
      if (!slice || !app.current) return;
      const box = event.target.getBoundingClientRect();
      const fx = (event.clientX - box.left) / box.width;
      const fy = (event.clientY - box.top) / box.height;
      const q = app.current.q.slice();
      q[slice.x] = slice.ranges[0][0] + fx * (slice.ranges[0][1] - slice.ranges[0][0]);
      q[slice.y] = slice.ranges[1][1] - fy * (slice.ranges[1][1] - slice.ranges[1][0]);
      setConfiguration(q);
    });
  }

  // ---------------------------------------------------------------- plans

  let planning = null; // the AbortController of the plan in flight

  $('start-from-sliders').addEventListener('click', () => {
    if (app.current) $('plan-start').value = formatConfiguration(app.current.q);
  });
  $('goal-from-sliders').addEventListener('click', () => {
    if (app.current) $('plan-goal').value = formatConfiguration(app.current.q);
  });
  $('plan-cancel').addEventListener('click', () => cancelPlan());

  function cancelPlan() {
    if (planning) planning.abort();
  }

  $('plan-form').addEventListener('submit', (event) => {
    event.preventDefault();
    runPlan().catch((e) => showError('plan', e));
  });

  async function runPlan() {
    if (!app.current || planning) return;
    const { name, scene } = app.current;
    if (!scene.plannable) {
      status('the planner plans for planar arms only so far', 'error');
      return;
    }
    const dof = scene.joints.length;
    const body = {
      start: parseConfiguration($('plan-start').value, dof),
      goal: parseConfiguration($('plan-goal').value, dof),
      d_min: Number($('plan-dmin').value),
      mode: $('plan-mode').value,
    };
    if (app.current.plan) app.current.plan.stop();
    planning = new AbortController();
    $('plan-cancel').hidden = false;
    $('plan-submit').disabled = true;
    document.body.dataset.plan = 'busy';
    const started = performance.now();
    const tick = setInterval(() => status(`planning… ${((performance.now() - started) / 1000).toFixed(1)} s`, 'busy'), 200);
    try {
      const answer = await request('POST', uiPath(name, '/plan'), body, planning.signal);
      const frames = framesOf(answer.path);
      const checkQs = answer.checks.map((c) => positionOn(answer.path, c.at));
      const posed = await poses(name, frames.concat(checkQs));
      if (!app.current || app.current.name !== name) return;
      app.current.plan = new PlanPlayer(answer, frames, posed.slice(0, frames.length), posed.slice(frames.length));
      status(`plan: ${answer.certified ? 'certified' : 'not certified'} in ${answer.seconds.toFixed(2)} s`);
      document.body.dataset.plan = 'done';
    } catch (e) {
      document.body.dataset.plan = e.name === 'AbortError' ? 'cancelled' : 'failed';
      if (e.name === 'AbortError') status('plan cancelled');
      else throw e;
    } finally {
      clearInterval(tick);
      planning = null;
      $('plan-cancel').hidden = true;
      $('plan-submit').disabled = false;
    }
  }

  /** The path's configuration at `at` (segment + fraction). */
  function positionOn(path, at) {
    const t = Math.min(Math.floor(at), path.length - 2);
    if (t < 0) return path[0].slice();
    return lerp(path[t], path[t + 1], Math.min(1, Math.max(0, at - t)));
  }

  /** Animation frames: every waypoint, and steps of at most 0.05 rad in between. */
  function framesOf(path) {
    const frames = [path[0]];
    const ats = [0];
    for (let t = 0; t + 1 < path.length; t++) {
      const step = Math.max(...path[t].map((x, i) => Math.abs(path[t + 1][i] - x)));
      const k = Math.max(1, Math.min(20, Math.ceil(step / 0.05)));
      for (let j = 1; j <= k; j++) {
        frames.push(lerp(path[t], path[t + 1], j / k));
        ats.push(t + j / k);
      }
    }
    frames.ats = ats;
    return frames;
  }

  class PlanPlayer {
    constructor(answer, frames, framePoses, checkPoses) {
      this.answer = answer;
      this.frames = frames;
      this.framePoses = framePoses;
      this.frame = 0;
      this.timer = null;
      const failing = answer.violations.map((v) => v.at);
      this.checks = answer.checks.map((c) => Object.assign({}, c, {
        failing: failing.some((at) => Math.abs(at - c.at) < 1e-9),
      }));
      app.current.view.setPlan({
        tips: framePoses.map((p) => p.tip),
        checkTips: checkPoses.map((p) => p.tip),
        checks: this.checks,
      });
      this.render();
    }

    render() {
      const a = this.answer;
      $('plan-result').hidden = false;
      const verdict = $('plan-verdict');
      verdict.className = 'verdict ' + (a.certified ? 'certified' : 'uncertified');
      verdict.dataset.certified = String(a.certified);
      verdict.textContent = a.certified
        ? `Certified: d ≥ ${a.d_min} along the whole path with probability ≥ ${a.confidence}`
        : `Not certified: ${a.reason}`;
      const sensorPoints = a.checks.filter((c) => c.source === 'sensor').length;
      facts($('plan-facts'), [
        ['mode', a.mode],
        ['waypoints', a.waypoints],
        ['end-effector length', fmt(a.length, 3)],
        ['min lower bound', fmt(a.min_lower_bound, 4)],
        ['check points', `${a.check_points} (${sensorPoints} read by the sensor)`],
        ['sensor answers', a.oracle_calls],
        ['repairs', a.repairs],
        ['optimiser iterations', a.iterations],
        ['queries', a.requests],
        ['per-point confidence', a.point_confidence.toPrecision(6)],
        ['model version', a.model_version],
        ['time', `${a.seconds.toFixed(2)} s`],
      ]);
      const range = $('plan-frame');
      range.max = String(this.frames.length - 1);
      range.value = '0';
      this.setFrame(0);
    }

    setFrame(i) {
      this.frame = Math.max(0, Math.min(this.frames.length - 1, i));
      $('plan-frame').value = String(this.frame);
      document.body.dataset.frame = String(this.frame);
      app.current.view.setFrame(this.framePoses[this.frame]);
      this.drawProfile();
    }

    play() {
      if (this.timer) return this.pause();
      if (this.frame >= this.frames.length - 1) this.setFrame(0);
      $('plan-play').firstChild.textContent = 'Pause ';
      let last = performance.now();
      const step = (now) => {
        if (!this.timer) return;
        if (now - last >= 33) {
          last = now;
          if (this.frame >= this.frames.length - 1) return this.pause();
          this.setFrame(this.frame + 1);
        }
        this.timer = requestAnimationFrame(step);
      };
      this.timer = requestAnimationFrame(step);
    }

    pause() {
      if (this.timer) cancelAnimationFrame(this.timer);
      this.timer = null;
      $('plan-play').firstChild.textContent = 'Play ';
    }

    stop() {
      this.pause();
      if (app.current && app.current.view) app.current.view.setPlan(null);
      $('plan-result').hidden = true;
    }

    drawProfile() {
      const canvas = $('plan-profile');
      const width = canvas.parentElement.clientWidth || 900;
      const height = 170;
      const ctx = setupCanvas(canvas, width, height);
      const a = this.answer;
      const segments = Math.max(1, a.path.length - 1);
      const finite = this.checks.map((c) => c.lower_bound).filter(Number.isFinite);
      const estimates = this.checks.map((c) => c.estimate).filter((v) => v !== null && Number.isFinite(v));
      const top = Math.max(a.d_min + 0.1, ...finite, ...estimates);
      const bottom = Math.min(0, a.d_min - 0.1, ...finite);
      const pad = { l: 44, r: 10, t: 10, b: 22 };
      const X = (at) => pad.l + (at / segments) * (width - pad.l - pad.r);
      const Y = (v) => pad.t + ((top - v) / (top - bottom)) * (height - pad.t - pad.b);
      ctx.fillStyle = '#fcfcfd';
      ctx.fillRect(0, 0, width, height);
      ctx.fillStyle = '#555';
      ctx.font = '11px system-ui, sans-serif';
      ctx.strokeStyle = '#ddd';
      // labelled lines, none closer than 12 px to the one before (d_min wins over 0)
      const labelled = [];
      for (const v of [a.d_min, 0, bottom, top]) {
        if (labelled.some((w) => Math.abs(Y(w) - Y(v)) < 12)) continue;
        labelled.push(v);
        ctx.beginPath(); ctx.moveTo(pad.l, Y(v)); ctx.lineTo(width - pad.r, Y(v)); ctx.stroke();
        ctx.fillText(fmt(v, 2), 4, Y(v) + 4);
      }
      ctx.fillText('waypoint 0', pad.l, height - 6);
      ctx.fillText(`waypoint ${segments}`, width - pad.r - 70, height - 6);
      ctx.save();
      ctx.strokeStyle = '#c0161c';
      ctx.setLineDash([5, 4]);
      ctx.beginPath(); ctx.moveTo(pad.l, Y(a.d_min)); ctx.lineTo(width - pad.r, Y(a.d_min)); ctx.stroke();
      ctx.restore();
      for (const c of this.checks) {
        if (c.estimate !== null && Number.isFinite(c.estimate)) {
          ctx.strokeStyle = '#e07b00';
          ctx.beginPath(); ctx.arc(X(c.at), Y(c.estimate), 3, 0, 2 * Math.PI); ctx.stroke();
        }
        const v = Number.isFinite(c.lower_bound) ? c.lower_bound : bottom;
        ctx.fillStyle = c.failing ? '#c0161c' : c.source === 'sensor' ? '#e07b00' : '#2b62c4';
        ctx.beginPath(); ctx.arc(X(c.at), Y(v), c.failing ? 4 : 2.2, 0, 2 * Math.PI); ctx.fill();
      }
      const at = this.frames.ats[this.frame];
      ctx.strokeStyle = '#1d3f80';
      ctx.beginPath(); ctx.moveTo(X(at), pad.t); ctx.lineTo(X(at), height - pad.b); ctx.stroke();
    }
  }

  $('plan-play').addEventListener('click', () => app.current && app.current.plan && app.current.plan.play());
  $('plan-frame').addEventListener('input', () => {
    const player = app.current && app.current.plan;
    if (player) {
      player.pause();
      player.setFrame(Number($('plan-frame').value));
    }
  });
  $('plan-to-sliders').addEventListener('click', () => {
    const player = app.current && app.current.plan;
    if (player) setConfiguration(player.frames[player.frame]);
  });
  $('plan-clear').addEventListener('click', () => {
    if (app.current && app.current.plan) {
      app.current.plan.stop();
      app.current.plan = null;
    }
  });

  // ---------------------------------------------------------------- keys

  document.addEventListener('keydown', (event) => {
    if (event.ctrlKey || event.metaKey || event.altKey) return;
    if (event.key === 'Escape') return cancelPlan();
    const target = event.target;
    const typing = target.matches && target.matches('input[type=text], input[type=number], input[type=password], select, textarea');
    if (typing) return;
    const onRange = target.matches && target.matches('input[type=range]');
    const player = app.current && app.current.plan;
    if (event.key === ' ' && player && !target.matches('button')) {
      event.preventDefault();
      player.play();
    } else if (onRange) {
      return;
    } else if (event.key === 's' && app.current) {
      renderSlice().catch((e) => showError('slice', e));
    } else if (event.key === 'p' && app.current) {
      $('plan-form').requestSubmit();
    } else if (event.key === 'r') {
      refresh();
    } else if (event.key === 'j' || event.key === 'k') {
      const names = app.environments.map((r) => r.name);
      if (!names.length) return;
      const i = app.current ? names.indexOf(app.current.name) : -1;
      const next = event.key === 'j' ? Math.min(names.length - 1, i + 1) : Math.max(0, i - 1);
      location.hash = 'env=' + encodeURIComponent(names[next]);
    }
  });

  // ---------------------------------------------------------------- start

  async function refresh() {
    try {
      await loadEnvironments();
      const name = selectedName();
      const row = app.environments.find((r) => r.name === name);
      if (app.current && row && row.ready && row.state.model_version !== app.current.state.model_version) {
        await openEnvironment(name);
      }
    } catch (e) {
      showError('environments', e);
    }
  }

  window.addEventListener('hashchange', () => {
    openEnvironment(selectedName()).catch((e) => showError('environment', e));
  });

  let polling = null;

  async function start() {
    $('app').hidden = false;
    $('forget-token').hidden = !app.config.token_required;
    try {
      const rows = await loadEnvironments();
      if (!selectedName() && rows.length) {
        history.replaceState(null, '', '#env=' + encodeURIComponent(rows[0].name));
      }
      await openEnvironment(selectedName());
    } catch (e) {
      showError('environments', e);
    }
    document.body.dataset.ready = 'true';
    // the list follows trainings, uploads and learning while the tab is shown
    if (!polling) {
      polling = setInterval(() => {
        if (document.visibilityState === 'visible' && !$('app').hidden) refresh();
      }, 5000);
    }
  }

  async function boot() {
    try {
      app.config = await request('GET', '/ui/config');
    } catch (e) {
      showError('config', e);
      return;
    }
    $('server-version').textContent = 'v' + app.config.version;
    if (app.config.token_required && !app.token) askForToken('');
    else start();
  }

  boot();
})();
