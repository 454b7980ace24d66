// A small WebGL point-cloud viewer: points arrive in chunks (the live scan), drag to orbit, wheel to zoom.
// Object frame of lasersurf: mm, z up along the turntable axis, the axis at x = y = 0.
"use strict";

class PointViewer {
  constructor(canvas) {
    this.canvas = canvas;
    const gl = canvas.getContext("webgl", { antialias: true, preserveDrawingBuffer: true });
    if (!gl) throw new Error("WebGL is not available in this browser");
    this.gl = gl;
    this.capacity = 0;
    this.count = 0;
    this.xyz = new Float32Array(0);
    this.rgb = new Uint8Array(0);
    this.laser = new Uint8Array(0);
    this.colours = new Uint8Array(0); // what is drawn (by the chosen mode)
    this.mode = "height";
    this.pointSize = 2;
    this.zmin = Infinity; this.zmax = -Infinity; this.rmax = 0;
    this.yaw = -0.6; this.pitch = 0.35; this.distance = 300; this.target = [0, 0, 40];
    this.moved = false; // the user turned or zoomed: the view no longer follows the growing cloud
    this.platformRadius = 100;
    this._program();
    this._pointer();
    this.dirty = true;
    const loop = () => { if (this.dirty) this.draw(); requestAnimationFrame(loop); };
    requestAnimationFrame(loop);
  }

  _program() {
    const gl = this.gl;
    const vs = `attribute vec3 pos; attribute vec3 col; uniform mat4 mvp; uniform float size; varying vec3 v;
      void main() { gl_Position = mvp * vec4(pos, 1.0); gl_PointSize = size; v = col; }`;
    const fs = `precision mediump float; varying vec3 v; void main() { gl_FragColor = vec4(v, 1.0); }`;
    const compile = (type, src) => {
      const s = gl.createShader(type); gl.shaderSource(s, src); gl.compileShader(s);
      if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(s));
      return s;
    };
    const p = gl.createProgram();
    gl.attachShader(p, compile(gl.VERTEX_SHADER, vs));
    gl.attachShader(p, compile(gl.FRAGMENT_SHADER, fs));
    gl.linkProgram(p);
    this.prog = p;
    this.loc = { pos: gl.getAttribLocation(p, "pos"), col: gl.getAttribLocation(p, "col"),
                 mvp: gl.getUniformLocation(p, "mvp"), size: gl.getUniformLocation(p, "size") };
    this.posBuf = gl.createBuffer();
    this.colBuf = gl.createBuffer();
    this.ringBuf = gl.createBuffer();
    this.ringColBuf = gl.createBuffer();
    this._ring();
  }

  _ring() { // the platform's rim and the axis, for orientation
    const n = 96, r = this.platformRadius, pts = [], cols = [];
    for (let i = 0; i < n; i++) {
      const a = 2 * Math.PI * i / n, b = 2 * Math.PI * (i + 1) / n;
      pts.push(r * Math.cos(a), r * Math.sin(a), 0, r * Math.cos(b), r * Math.sin(b), 0);
    }
    pts.push(0, 0, 0, 0, 0, 20, 0, 0, 0, 20, 0, 0);
    for (let i = 0; i < pts.length / 3; i++) cols.push(90, 96, 104);
    const gl = this.gl;
    this.ringCount = pts.length / 3;
    gl.bindBuffer(gl.ARRAY_BUFFER, this.ringBuf); gl.bufferData(gl.ARRAY_BUFFER, new Float32Array(pts), gl.STATIC_DRAW);
    gl.bindBuffer(gl.ARRAY_BUFFER, this.ringColBuf); gl.bufferData(gl.ARRAY_BUFFER, new Uint8Array(cols), gl.STATIC_DRAW);
  }

  setPlatform(radius) { this.platformRadius = radius; this._ring(); this.dirty = true; }

  clear() {
    this.count = 0; this.zmin = Infinity; this.zmax = -Infinity; this.rmax = 0; this.moved = false;
    this.dirty = true;
  }

  _grow(n) {
    if (this.count + n <= this.capacity) return;
    let cap = Math.max(1024, this.capacity);
    while (cap < this.count + n) cap *= 2;
    const xyz = new Float32Array(cap * 3); xyz.set(this.xyz.subarray(0, this.count * 3)); this.xyz = xyz;
    const rgb = new Uint8Array(cap * 3); rgb.set(this.rgb.subarray(0, this.count * 3)); this.rgb = rgb;
    const las = new Uint8Array(cap); las.set(this.laser.subarray(0, this.count)); this.laser = las;
    const col = new Uint8Array(cap * 3); col.set(this.colours.subarray(0, this.count * 3)); this.colours = col;
    this.capacity = cap;
    const gl = this.gl;
    gl.bindBuffer(gl.ARRAY_BUFFER, this.posBuf); gl.bufferData(gl.ARRAY_BUFFER, this.xyz.byteLength, gl.DYNAMIC_DRAW);
    gl.bufferSubData(gl.ARRAY_BUFFER, 0, this.xyz.subarray(0, this.count * 3));
    gl.bindBuffer(gl.ARRAY_BUFFER, this.colBuf); gl.bufferData(gl.ARRAY_BUFFER, this.colours.byteLength, gl.DYNAMIC_DRAW);
    gl.bufferSubData(gl.ARRAY_BUFFER, 0, this.colours.subarray(0, this.count * 3));
  }

  // xyz: Float32Array (3n), rgb: Uint8Array (3n), laser: number or Uint8Array (n)
  add(xyz, rgb, laser) {
    const n = xyz.length / 3;
    if (!n) return;
    this._grow(n);
    const start = this.count;
    this.xyz.set(xyz, start * 3);
    this.rgb.set(rgb, start * 3);
    if (typeof laser === "number") this.laser.fill(laser, start, start + n); else this.laser.set(laser, start);
    let zmin = this.zmin, zmax = this.zmax, rmax = this.rmax;
    for (let i = 0; i < n; i++) {
      const x = xyz[3 * i], y = xyz[3 * i + 1], z = xyz[3 * i + 2];
      if (z < zmin) zmin = z; if (z > zmax) zmax = z;
      const r = Math.hypot(x, y); if (r > rmax) rmax = r;
    }
    const rescale = zmin < this.zmin - 1 || zmax > this.zmax + 1;
    this.zmin = zmin; this.zmax = zmax; this.rmax = rmax;
    this.count += n;
    if (this.mode === "height" && rescale) this._recolour(0, this.count); else this._recolour(start, this.count);
    const gl = this.gl;
    gl.bindBuffer(gl.ARRAY_BUFFER, this.posBuf);
    gl.bufferSubData(gl.ARRAY_BUFFER, start * 12, this.xyz.subarray(start * 3, this.count * 3));
    if (!this.moved) this.fit();
    this.dirty = true;
  }

  setMode(mode) { this.mode = mode; this._recolour(0, this.count); this.dirty = true; }

  _recolour(from, to) {
    const c = this.colours, span = Math.max(this.zmax - this.zmin, 1e-6);
    for (let i = from; i < to; i++) {
      let r, g, b;
      if (this.mode === "laser") {
        [r, g, b] = this.laser[i] === 1 ? [255, 110, 60] : this.laser[i] === 2 ? [70, 200, 255] : [200, 255, 120];
      } else if (this.mode === "rgb") {
        // the recorded colours are dim under a scanner's lighting: stretched for the eye
        r = Math.min(255, this.rgb[3 * i] * 3); g = Math.min(255, this.rgb[3 * i + 1] * 3); b = Math.min(255, this.rgb[3 * i + 2] * 3);
      } else {
        const t = (this.xyz[3 * i + 2] - this.zmin) / span; // jet: blue (bottom) -> red (top)
        const clamp = (v) => 255 * Math.min(1, Math.max(0, v));
        r = clamp(1.5 - Math.abs(4 * t - 3)); g = clamp(1.5 - Math.abs(4 * t - 2)); b = clamp(1.5 - Math.abs(4 * t - 1));
      }
      c[3 * i] = r; c[3 * i + 1] = g; c[3 * i + 2] = b;
    }
    const gl = this.gl;
    gl.bindBuffer(gl.ARRAY_BUFFER, this.colBuf);
    if (to > from) gl.bufferSubData(gl.ARRAY_BUFFER, from * 3, this.colours.subarray(from * 3, to * 3));
  }

  fit() { // frame the cloud so far: target at the middle of its height, the whole of it in view
    if (!this.count) return;
    const h = this.zmax - this.zmin, size = Math.max(h, 2 * this.rmax, 20);
    this.target = [0, 0, (this.zmin + this.zmax) / 2];
    this.distance = 0.75 * size / Math.tan(Math.PI / 8);
    this.dirty = true;
  }

  resetView() { this.yaw = -0.6; this.pitch = 0.35; this.moved = false; this.fit(); }

  _pointer() {
    const c = this.canvas;
    let last = null, pan = false;
    c.addEventListener("mousedown", (e) => { last = [e.clientX, e.clientY]; pan = e.shiftKey || e.button === 2; e.preventDefault(); });
    c.addEventListener("contextmenu", (e) => e.preventDefault());
    window.addEventListener("mouseup", () => { last = null; });
    window.addEventListener("mousemove", (e) => {
      if (!last) return;
      const dx = e.clientX - last[0], dy = e.clientY - last[1];
      last = [e.clientX, e.clientY];
      if (pan) {
        const s = this.distance / 600;
        const cy = Math.cos(this.yaw), sy = Math.sin(this.yaw);
        this.target[0] -= s * dx * -sy; this.target[1] -= s * dx * cy; this.target[2] += s * dy;
      } else {
        this.yaw -= dx * 0.008;
        this.pitch = Math.max(-1.5, Math.min(1.5, this.pitch + dy * 0.008));
      }
      this.moved = true;
      this.dirty = true;
    });
    c.addEventListener("wheel", (e) => {
      this.distance *= Math.exp(e.deltaY * 0.001);
      this.moved = true;
      this.dirty = true;
      e.preventDefault();
    }, { passive: false });
  }

  _mvp() {
    const w = this.canvas.width, h = this.canvas.height;
    const f = 1 / Math.tan(Math.PI / 8), near = this.distance / 100, far = this.distance * 10;
    const proj = [f * h / w, 0, 0, 0, 0, f, 0, 0, 0, 0, (far + near) / (near - far), -1, 0, 0, 2 * far * near / (near - far), 0];
    const cp = Math.cos(this.pitch), sp = Math.sin(this.pitch), cy = Math.cos(this.yaw), sy = Math.sin(this.yaw);
    const eye = [this.target[0] + this.distance * cp * cy, this.target[1] + this.distance * cp * sy, this.target[2] + this.distance * sp];
    const zf = norm(sub(eye, this.target)), xs = norm(cross([0, 0, 1], zf)), ys = cross(zf, xs);
    const view = [xs[0], ys[0], zf[0], 0, xs[1], ys[1], zf[1], 0, xs[2], ys[2], zf[2], 0,
                  -dot(xs, eye), -dot(ys, eye), -dot(zf, eye), 1];
    return mul(proj, view);
  }

  draw() {
    this.dirty = false;
    const gl = this.gl, c = this.canvas;
    const dpr = window.devicePixelRatio || 1;
    const w = Math.max(1, Math.round(c.clientWidth * dpr)), h = Math.max(1, Math.round(c.clientHeight * dpr));
    if (c.width !== w || c.height !== h) { c.width = w; c.height = h; }
    gl.viewport(0, 0, w, h);
    gl.clearColor(0.043, 0.051, 0.063, 1);
    gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
    gl.enable(gl.DEPTH_TEST);
    gl.useProgram(this.prog);
    gl.uniformMatrix4fv(this.loc.mvp, false, new Float32Array(this._mvp()));
    gl.uniform1f(this.loc.size, this.pointSize * dpr);
    const bind = (posBuf, colBuf) => {
      gl.bindBuffer(gl.ARRAY_BUFFER, posBuf); gl.enableVertexAttribArray(this.loc.pos);
      gl.vertexAttribPointer(this.loc.pos, 3, gl.FLOAT, false, 0, 0);
      gl.bindBuffer(gl.ARRAY_BUFFER, colBuf); gl.enableVertexAttribArray(this.loc.col);
      gl.vertexAttribPointer(this.loc.col, 3, gl.UNSIGNED_BYTE, true, 0, 0);
    };
    bind(this.ringBuf, this.ringColBuf);
    gl.drawArrays(gl.LINES, 0, this.ringCount);
    if (this.count) { bind(this.posBuf, this.colBuf); gl.drawArrays(gl.POINTS, 0, this.count); }
  }
}

function sub(a, b) { return [a[0] - b[0], a[1] - b[1], a[2] - b[2]]; }
function dot(a, b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
function cross(a, b) { return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]; }
function norm(a) { const n = Math.hypot(a[0], a[1], a[2]) || 1; return [a[0] / n, a[1] / n, a[2] / n]; }
function mul(a, b) { // column-major 4x4: a * b
  const o = new Array(16).fill(0);
  for (let c = 0; c < 4; c++) for (let r = 0; r < 4; r++) for (let k = 0; k < 4; k++) o[4 * c + r] += a[4 * k + r] * b[4 * c + k];
  return o;
}
