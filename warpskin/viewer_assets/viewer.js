// The warpskin viewer page: loads the embedded glTF files with three.js (the rig, which
// three.js skins for LBS, and one baked file per other method, played as morph targets),
// plays them on one timeline, and exposes window.warpskin for tests and scripts.
(function () {
  "use strict";
  const { THREE, GLTFLoader, OrbitControls } = window.WarpskinThree;
  const config = JSON.parse(document.getElementById("warpskin-config").textContent);
  const times = config.times;
  const t0 = times[0], t1 = times[times.length - 1];
  const $ = (id) => document.getElementById(id);

  let resolveReady, rejectReady;
  const api = {
    ready: new Promise((resolve, reject) => { resolveReady = resolve; rejectReady = reject; }),
    loaded: false,
    error: null,
    config: config,
    methods: config.methods.slice(),
    method: config.methods[0],
    time: t0,
    playing: false,
    setTime: setTime,
    setMethod: setMethod,
    positions: positions,
    setSideBySide: setSideBySide,
    setSkeleton: setSkeleton,
    setColour: setColour,
    vertexCount: () => rig.mesh.geometry.attributes.position.count,
  };
  window.warpskin = api;

  const canvas = $("view");
  const renderer = new THREE.WebGLRenderer({ canvas: canvas, antialias: true });
  renderer.setPixelRatio(window.devicePixelRatio || 1);
  const scene = new THREE.Scene();
  scene.background = new THREE.Color(0x20242b);
  scene.add(new THREE.HemisphereLight(0xffffff, 0x404050, 2.0));
  const sun = new THREE.DirectionalLight(0xffffff, 1.5);
  scene.add(sun);
  const camera = new THREE.PerspectiveCamera(40, 1, 0.01, 1000);
  const controls = new OrbitControls(camera, canvas);

  // one neutral material for every method (baked files carry no normals: flat shading for all,
  // so the methods look alike but for their shapes), and one coloured by vertex
  const plain = new THREE.MeshStandardMaterial({ color: 0xc8c4bc, roughness: 0.85, flatShading: true, side: THREE.DoubleSide });
  const coloured = new THREE.MeshStandardMaterial({ vertexColors: true, roughness: 0.85, flatShading: true, side: THREE.DoubleSide });

  let rig = null;          // the rig's entry (skinned by three.js), shown as "lbs" when asked for
  const entries = {};      // method -> {group, mesh, mixer, action}
  let skeletonHelper = null;
  let sideBySide = false, colourMode = "plain", spacing = 1;

  function decode(id) {
    const text = $(id).textContent.trim();
    const binary = atob(text);
    const bytes = new Uint8Array(binary.length);
    for (let i = 0; i < binary.length; i++) bytes[i] = binary.charCodeAt(i);
    return bytes.buffer;
  }

  function parse(buffer) {
    return new Promise((resolve, reject) => new GLTFLoader().parse(buffer, "", resolve, reject));
  }

  function makeEntry(gltf, clipName) {
    const group = new THREE.Group();
    group.add(gltf.scene);
    scene.add(group);
    let mesh = null;
    gltf.scene.traverse((o) => { if (!mesh && o.isMesh) mesh = o; });
    mesh.frustumCulled = false;  // skinned and morphed shapes leave their rest bounds
    mesh.material = plain;
    const mixer = new THREE.AnimationMixer(gltf.scene);
    const clip = gltf.animations.find((a) => a.name === clipName) || gltf.animations[0];
    let action = null;
    if (clip) {
      action = mixer.clipAction(clip);
      action.setLoop(THREE.LoopOnce, 1);
      action.clampWhenFinished = true;  // past its end a clip holds its last key
      action.play();
    }
    mesh.geometry.setAttribute("color", new THREE.BufferAttribute(new Float32Array(mesh.geometry.attributes.position.count * 3), 3));
    return { group: group, mesh: mesh, mixer: mixer, action: action };
  }

  // Every clip at time t (seconds on the animation's clock), then the matrices
  function setTime(t) {
    t = Math.min(Math.max(Number(t), t0), t1);
    api.time = t;
    for (const e of allEntries()) {
      if (e.action) {
        e.action.reset();   // time 0, not paused: mixer.update(t) then evaluates the clip at t
        e.mixer.update(t);
      }
    }
    scene.updateMatrixWorld(true);
    if (colourMode.startsWith("difference")) paintDifference();
    updateClock();
    return t;
  }

  function setMethod(name) {
    if (!(name in entries)) throw new Error("no method " + name + "; the page has " + api.methods.join(", "));
    api.method = name;
    $("method").value = name;
    layout();
  }

  function setSideBySide(on) { sideBySide = !!on; $("side").checked = sideBySide; layout(); }
  function setSkeleton(on) { skeletonHelper.visible = !!on; $("skeleton").checked = !!on; }

  function setColour(mode) {
    colourMode = mode;
    $("colour").value = mode;
    for (const e of allEntries()) e.mesh.material = mode === "plain" ? plain : coloured;
    if (mode === "weights") paintWeights();
    else if (mode.startsWith("difference")) paintDifference();
    else $("legend").textContent = "";
  }

  // (m * 3) displayed positions of a method (default: the current one) as three.js computes
  // them (its CPU skinning, the same as its shader's; the morph-target mix), in the
  // character's own space (without the side-by-side offset)
  function positions(name) {
    const e = entries[name || api.method];
    scene.updateMatrixWorld(true);
    const toPage = new THREE.Matrix4().copy(e.group.matrixWorld).invert().multiply(e.mesh.matrixWorld);
    const count = e.mesh.geometry.attributes.position.count;
    const out = new Array(count * 3);
    const v = new THREE.Vector3();
    for (let i = 0; i < count; i++) {
      e.mesh.getVertexPosition(i, v).applyMatrix4(toPage);
      out[3 * i] = v.x; out[3 * i + 1] = v.y; out[3 * i + 2] = v.z;
    }
    return out;
  }

  function allEntries() {
    const list = Object.values(entries);
    if (!list.includes(rig)) list.push(rig);
    return list;
  }

  function layout() {
    const shown = sideBySide ? api.methods : [api.method];
    for (const e of allEntries()) e.group.visible = false;
    shown.forEach((name, i) => {
      const e = entries[name];
      e.group.visible = true;
      e.group.position.set((i - (shown.length - 1) / 2) * spacing, 0, 0);
    });
    if (!shown.includes("lbs")) rig.group.position.copy(entries[shown[0]].group.position);
    aim(shown.length);
    scene.updateMatrixWorld(true);
  }

  // Each bone a colour; a vertex the mix of its bones' colours by their weights
  function paintWeights() {
    const geometry = rig.mesh.geometry;
    const index = geometry.attributes.skinIndex, weight = geometry.attributes.skinWeight;
    const palette = [];
    const bones = rig.mesh.skeleton.bones.length;
    for (let b = 0; b < bones; b++) palette.push(new THREE.Color().setHSL((b * 0.618034) % 1, 0.65, 0.55));
    const colours = new Float32Array(index.count * 3);
    for (let i = 0; i < index.count; i++) {
      for (let j = 0; j < 4; j++) {
        const w = weight.getComponent(i, j);
        if (w === 0) continue;
        const c = palette[index.getComponent(i, j)];
        colours[3 * i] += w * c.r; colours[3 * i + 1] += w * c.g; colours[3 * i + 2] += w * c.b;
      }
    }
    for (const e of allEntries()) {
      e.mesh.geometry.attributes.color.array.set(colours);
      e.mesh.geometry.attributes.color.needsUpdate = true;
    }
    $("legend").textContent = bones + " bones";
  }

  // Each vertex coloured by its distance to the reference method's, over the largest
  function paintDifference() {
    const reference = colourMode.slice("difference ".length);
    const ref = positions(reference);
    let largest = 0;
    const distances = {};
    for (const name of api.methods) {
      const p = positions(name);
      const d = new Float32Array(p.length / 3);
      for (let i = 0; i < d.length; i++) {
        d[i] = Math.hypot(p[3 * i] - ref[3 * i], p[3 * i + 1] - ref[3 * i + 1], p[3 * i + 2] - ref[3 * i + 2]);
        largest = Math.max(largest, d[i]);
      }
      distances[name] = d;
    }
    const low = new THREE.Color(0x8a93a6), high = new THREE.Color(0xd7301f), c = new THREE.Color();
    for (const name of api.methods) {
      const d = distances[name], colours = entries[name].mesh.geometry.attributes.color;
      for (let i = 0; i < d.length; i++) {
        c.copy(low).lerp(high, largest > 0 ? d[i] / largest : 0);
        colours.array[3 * i] = c.r; colours.array[3 * i + 1] = c.g; colours.array[3 * i + 2] = c.b;
      }
      colours.needsUpdate = true;
    }
    $("legend").textContent = "red: " + (largest / config.size).toExponential(2) + " of the size from " + reference;
  }

  function frameAt(t) {
    let lo = 0, hi = times.length - 1;
    while (lo < hi) {
      const mid = (lo + hi + 1) >> 1;
      if (times[mid] <= t) lo = mid; else hi = mid - 1;
    }
    return lo;
  }

  function updateClock() {
    $("timeline").value = String(api.time);
    $("clock").textContent = "t = " + api.time.toFixed(3) + " s · frame " + (frameAt(api.time) + 1) + " / " + times.length;
  }

  function resize() {
    const w = window.innerWidth, h = window.innerHeight;
    renderer.setSize(w, h, false);
    camera.aspect = w / Math.max(h, 1);
    camera.updateProjectionMatrix();
  }

  // The rest mesh's bounds: the camera, the light, the ground grid and the side-by-side spacing
  let centre = null, reach = 1, aimedAt = 0;
  function frameScene() {
    const box = new THREE.Box3().setFromBufferAttribute(rig.mesh.geometry.attributes.position).applyMatrix4(rig.mesh.matrixWorld);
    const size = box.getSize(new THREE.Vector3());
    centre = box.getCenter(new THREE.Vector3());
    spacing = Math.max(size.x, size.z) * 1.25;
    reach = Math.max(size.length(), 1e-6);
    camera.near = reach / 100; camera.far = reach * 100;
    sun.position.set(centre.x + reach, centre.y + 2 * reach, centre.z + reach);
    const grid = new THREE.GridHelper(reach * 6, 24, 0x666a73, 0x3a3e46);
    grid.position.set(centre.x, box.min.y, centre.z);
    scene.add(grid);
  }

  // Back far enough to see `shown` characters side by side (only when that count changes,
  // so switching the method keeps the user's view)
  function aim(shown) {
    if (shown === aimedAt) return;
    aimedAt = shown;
    const across = (shown - 1) * spacing;
    const distance = 1.5 * reach + 0.9 * across / Math.max(camera.aspect, 0.5);
    camera.position.set(centre.x, centre.y + 0.25 * reach, centre.z + distance);
    controls.target.copy(centre);
    controls.update();
  }

  function buildControls() {
    $("title").textContent = config.name + " · " + config.animation + " · three.js r" + config.three.split(".")[1];
    const timeline = $("timeline");
    timeline.min = String(t0); timeline.max = String(t1);
    timeline.addEventListener("input", () => { api.playing = false; updatePlay(); setTime(Number(timeline.value)); });
    const method = $("method");
    for (const name of api.methods) method.add(new Option(name, name));
    method.addEventListener("change", () => setMethod(method.value));
    $("side").addEventListener("change", (ev) => setSideBySide(ev.target.checked));
    $("skeleton").addEventListener("change", (ev) => setSkeleton(ev.target.checked));
    const colour = $("colour");
    colour.add(new Option("plain", "plain"));
    colour.add(new Option("bone weights", "weights"));
    for (const name of api.methods) colour.add(new Option("difference to " + name, "difference " + name));
    colour.addEventListener("change", () => setColour(colour.value));
    $("play").addEventListener("click", () => { api.playing = !api.playing; updatePlay(); });
    window.addEventListener("keydown", (ev) => {
      if (ev.code === "Space" && ev.target.tagName !== "SELECT") { ev.preventDefault(); api.playing = !api.playing; updatePlay(); }
    });
    window.addEventListener("resize", resize);
  }

  // The method's name over each character shown
  const labels = {};
  function placeLabels() {
    const v = new THREE.Vector3();
    for (const name of api.methods) {
      if (!labels[name]) {
        labels[name] = document.createElement("div");
        labels[name].className = "label";
        labels[name].textContent = name;
        document.body.appendChild(labels[name]);
      }
      const e = entries[name], label = labels[name];
      label.style.display = e.group.visible ? "block" : "none";
      if (!e.group.visible) continue;
      v.set(centre.x, centre.y + 0.3 * reach, centre.z).add(e.group.position).project(camera);
      label.style.left = ((v.x + 1) / 2 * window.innerWidth) + "px";
      label.style.top = ((1 - v.y) / 2 * window.innerHeight) + "px";
    }
  }

  function updatePlay() { $("play").innerHTML = api.playing ? "&#10074;&#10074;" : "&#9654;"; }

  let last = null;
  function tick(now) {
    if (api.playing && last !== null) {
      let t = api.time + (now - last) / 1000;
      if (t > t1) t = t0 + (t - t1) % Math.max(t1 - t0, 1e-9);
      setTime(t);
    }
    last = now;
    placeLabels();
    renderer.render(scene, camera);
    requestAnimationFrame(tick);
  }

  async function load() {
    const rigGltf = await parse(decode("glb-rig"));
    rig = makeEntry(rigGltf, config.animation);
    if (api.methods.includes("lbs")) entries.lbs = rig;
    for (const name of api.methods) {
      if (name === "lbs") continue;
      entries[name] = makeEntry(await parse(decode("glb-" + name)), "baked");
    }
    skeletonHelper = new THREE.SkeletonHelper(rigGltf.scene);
    skeletonHelper.visible = false;
    scene.add(skeletonHelper);
    buildControls();
    resize();
    setTime(t0);
    frameScene();
    layout();
    setColour("plain");
    renderer.render(scene, camera);
    $("status").textContent = "";
    api.loaded = true;
    resolveReady(true);
    requestAnimationFrame(tick);
  }

  load().catch((err) => {
    api.error = String(err && err.stack ? err.stack : err);
    $("status").textContent = "could not load: " + err;
    rejectReady(err);
  });
})();
