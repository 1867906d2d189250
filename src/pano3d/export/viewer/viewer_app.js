// pano3d point-cloud viewer. Reads the JSON block #pano3d-data, needs the THREE global.
// Every string from the data is shown with textContent (never innerHTML).
(function () {
  "use strict";
  const data = JSON.parse(document.getElementById("pano3d-data").textContent);

  function bytes(b64) {
    const text = atob(b64);
    const out = new Uint8Array(text.length);
    for (let i = 0; i < text.length; i++) out[i] = text.charCodeAt(i);
    return out;
  }
  const f32 = (b64) => new Float32Array(bytes(b64).buffer);
  const i32 = (b64) => new Int32Array(bytes(b64).buffer);

  const count = data.count;
  const positions = f32(data.positions);
  const rgb = bytes(data.colors);
  const confidence = f32(data.confidence);
  const confidenceIndex = bytes(data.confidence_index);
  const semantic = i32(data.semantic);
  const instance = i32(data.instance);
  const classPalette = bytes(data.class_palette);
  const instancePalette = bytes(data.instance_palette);
  const viridis = bytes(data.viridis);
  const queries = data.queries.map((q) => ({ text: q.text, values: bytes(q.values), max: q.max }));
  const segmentsById = new Map(data.segments.map((s) => [s.id, s]));

  // ---------------------------------------------------------------- scene
  const container = document.getElementById("view");
  const renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(window.devicePixelRatio || 1);
  renderer.setClearColor(0x15171c);
  container.appendChild(renderer.domElement);
  const scene = new THREE.Scene();
  const camera = new THREE.PerspectiveCamera(55, 1, 1e-3, 1e4);

  const geometry = new THREE.BufferGeometry();
  geometry.setAttribute("position", new THREE.BufferAttribute(positions, 3));
  const colorArray = new Uint8Array(count * 3);
  const colorAttribute = new THREE.BufferAttribute(colorArray, 3, true);
  geometry.setAttribute("color", colorAttribute);
  geometry.computeBoundingSphere();
  // framing: median point and 95th-percentile radius computed in Python, so that a few stray points
  // far away do not shrink the cloud to a dot (three.js keeps the exact sphere for its raycaster)
  const sphere = data.framing
    ? new THREE.Sphere(new THREE.Vector3(...data.framing.center), data.framing.radius)
    : geometry.boundingSphere || new THREE.Sphere(new THREE.Vector3(), 1);
  const radius = Math.max(sphere.radius, 1e-3);
  const material = new THREE.PointsMaterial({ size: radius * 0.004, vertexColors: true, sizeAttenuation: true });
  const cloud = new THREE.Points(geometry, material);
  scene.add(cloud);

  const frustumPositions = f32(data.frustums);
  const frustumGeometry = new THREE.BufferGeometry();
  frustumGeometry.setAttribute("position", new THREE.BufferAttribute(frustumPositions, 3));
  const frustums = new THREE.LineSegments(frustumGeometry, new THREE.LineBasicMaterial({ color: 0xff4020 }));
  frustums.visible = frustumPositions.length > 0;
  scene.add(frustums);

  // Start behind the first photo's camera, looking the way it looked (OpenCV axes: y down).
  const controls = new THREE.OrbitControls(camera, renderer.domElement);
  const pose = data.first_camera; // row-major 4x4 camera-to-world
  const center = new THREE.Vector3(pose[3], pose[7], pose[11]);
  const forward = new THREE.Vector3(pose[2], pose[6], pose[10]).normalize();
  const down = new THREE.Vector3(pose[1], pose[5], pose[9]).normalize();
  camera.up.copy(down).multiplyScalar(-1);
  camera.position.copy(center).addScaledVector(forward, -0.3 * radius);
  controls.target.copy(sphere.center);
  controls.update();

  function resize() {
    const width = container.clientWidth || window.innerWidth;
    const height = container.clientHeight || window.innerHeight;
    renderer.setSize(width, height, false);
    camera.aspect = width / Math.max(height, 1);
    camera.updateProjectionMatrix();
  }
  window.addEventListener("resize", resize);

  // ---------------------------------------------------------------- colouring and legend
  const modeSelect = document.getElementById("mode");
  const legend = document.getElementById("legend");
  const modes = [
    ["rgb", "RGB"],
    ["semantic", "Semantic"],
    ["instance", "Instance"],
    ["confidence", "Confidence"],
  ];
  queries.forEach((q, i) => modes.push(["query:" + i, "Query: " + q.text]));
  for (const [value, label] of modes) {
    const option = document.createElement("option");
    option.value = value;
    option.textContent = label;
    modeSelect.appendChild(option);
  }

  function paletteColor(palette, index) {
    const n = palette.length / 3;
    const i = index >= 0 && index < n - 1 ? index : n - 1; // last entry = "none"
    return [palette[3 * i], palette[3 * i + 1], palette[3 * i + 2]];
  }

  // ---------------------------------------------------------------- filters
  // Points are drawn through an index buffer of the visible ones: confidence >= the slider, class
  // not hidden, segment not hidden. Clicking a legend row hides / shows its class or segment.
  const hiddenClasses = new Set();
  const hiddenSegments = new Set();
  let minConfidenceIndex = 0;
  let shown = count;
  function updateVisibility() {
    const visible = new Uint32Array(count);
    let n = 0;
    for (let i = 0; i < count; i++) {
      if (confidenceIndex[i] < minConfidenceIndex) continue;
      if (hiddenClasses.size && hiddenClasses.has(semantic[i])) continue;
      if (hiddenSegments.size && hiddenSegments.has(instance[i])) continue;
      visible[n++] = i;
    }
    geometry.setIndex(new THREE.BufferAttribute(visible.slice(0, n), 1));
    shown = n;
    document.body.dataset.shown = String(n);
    document.getElementById("stats").textContent =
      (n === count ? count.toLocaleString("en") : n.toLocaleString("en") + " of " + count.toLocaleString("en")) +
      " points, " + data.frame_names.length + " cameras, " + data.segments.length + " segments";
  }
  function confidenceAt(index) {
    const [lo, hi] = data.confidence_range;
    return lo * Math.pow(hi / Math.max(lo, 1e-9), index / 255);
  }

  function legendRow(color, text, hiddenSet, key) {
    const row = document.createElement("div");
    row.className = "legend-row";
    if (hiddenSet) {
      row.classList.add("filter");
      row.classList.toggle("hidden", hiddenSet.has(key));
      row.title = "click to hide / show";
      row.addEventListener("click", () => {
        if (hiddenSet.has(key)) hiddenSet.delete(key);
        else hiddenSet.add(key);
        row.classList.toggle("hidden", hiddenSet.has(key));
        updateVisibility();
      });
    }
    const swatch = document.createElement("span");
    swatch.className = "swatch";
    swatch.style.background = "rgb(" + color.join(",") + ")";
    const label = document.createElement("span");
    label.textContent = text;
    row.appendChild(swatch);
    row.appendChild(label);
    legend.appendChild(row);
  }

  function fillLegend(mode) {
    legend.replaceChildren();
    const title = document.createElement("div");
    title.className = "legend-title";
    legend.appendChild(title);
    if (mode === "instance") {
      title.textContent = "Instances";
      for (const s of data.segments) {
        if (s.shown_points > 0) {
          legendRow(paletteColor(instancePalette, s.id), "#" + s.id + " " + s.class_name, hiddenSegments, s.id);
        }
      }
      legendRow(paletteColor(instancePalette, -1), "no segment", hiddenSegments, 0);
    } else if (mode === "confidence") {
      title.textContent = "Confidence (log scale)";
      legendRow([viridis[0], viridis[1], viridis[2]], "low  " + data.confidence_range[0].toFixed(2));
      legendRow([viridis[765], viridis[766], viridis[767]], "high " + data.confidence_range[1].toFixed(2));
    } else if (mode.startsWith("query:")) {
      const q = queries[Number(mode.slice(6))];
      title.textContent = "Relevance";
      legendRow([60, 60, 60], "0");
      legendRow([40, 230, 60], q.max.toFixed(3) + "  \u201c" + q.text + "\u201d");
    } else {
      title.textContent = mode === "rgb" ? "Classes (Semantic mode colours)" : "Classes";
      data.present_classes.forEach((c) => legendRow(paletteColor(classPalette, c), data.class_names[c], hiddenClasses, c));
    }
    if (mode === "instance" || mode === "rgb" || mode === "semantic") {
      const hint = document.createElement("div");
      hint.className = "legend-hint";
      hint.textContent = "Click a row to hide or show it.";
      legend.appendChild(hint);
    }
  }

  function applyMode(mode) {
    const out = colorArray;
    if (mode === "rgb") {
      out.set(rgb);
    } else if (mode === "semantic" || mode === "instance") {
      const labels = mode === "semantic" ? semantic : instance;
      const palette = mode === "semantic" ? classPalette : instancePalette;
      for (let i = 0; i < count; i++) {
        const c = paletteColor(palette, mode === "instance" && labels[i] === 0 ? -1 : labels[i]);
        out[3 * i] = c[0];
        out[3 * i + 1] = c[1];
        out[3 * i + 2] = c[2];
      }
    } else if (mode === "confidence") {
      for (let i = 0; i < count; i++) {
        const j = 3 * confidenceIndex[i];
        out[3 * i] = viridis[j];
        out[3 * i + 1] = viridis[j + 1];
        out[3 * i + 2] = viridis[j + 2];
      }
    } else {
      const values = queries[Number(mode.slice(6))].values;
      for (let i = 0; i < count; i++) {
        const t = values[i] / 255;
        out[3 * i] = 60 * (1 - t) + 40 * t;
        out[3 * i + 1] = 60 * (1 - t) + 230 * t;
        out[3 * i + 2] = 60 * (1 - t) + 60 * t;
      }
    }
    colorAttribute.needsUpdate = true;
    fillLegend(mode);
    document.body.dataset.mode = mode;
  }
  modeSelect.addEventListener("change", () => applyMode(modeSelect.value));

  document.getElementById("point-size").addEventListener("input", (event) => {
    material.size = radius * 0.004 * Number(event.target.value);
  });
  const confidenceSlider = document.getElementById("min-confidence");
  const confidenceLabel = document.getElementById("min-confidence-value");
  function setMinConfidence(index) {
    minConfidenceIndex = Math.max(0, Math.min(255, Math.round(index)));
    confidenceSlider.value = String(minConfidenceIndex);
    confidenceLabel.textContent = minConfidenceIndex === 0 ? "all" : "\u2265 " + confidenceAt(minConfidenceIndex).toFixed(2);
    updateVisibility();
  }
  confidenceSlider.addEventListener("input", () => setMinConfidence(Number(confidenceSlider.value)));
  const camerasBox = document.getElementById("show-cameras");
  camerasBox.disabled = frustumPositions.length === 0;
  camerasBox.addEventListener("change", () => (frustums.visible = camerasBox.checked && frustumPositions.length > 0));

  // ---------------------------------------------------------------- click to inspect
  const info = document.getElementById("info");
  const raycaster = new THREE.Raycaster();
  const pointer = new THREE.Vector2();
  let downAt = null;
  renderer.domElement.addEventListener("pointerdown", (e) => (downAt = [e.clientX, e.clientY]));
  renderer.domElement.addEventListener("pointerup", (event) => {
    if (!downAt || Math.hypot(event.clientX - downAt[0], event.clientY - downAt[1]) > 4) return;
    const rect = renderer.domElement.getBoundingClientRect();
    pointer.set(((event.clientX - rect.left) / rect.width) * 2 - 1, -((event.clientY - rect.top) / rect.height) * 2 + 1);
    raycaster.params.Points.threshold = material.size * 1.5;
    raycaster.setFromCamera(pointer, camera);
    const hit = raycaster.intersectObject(cloud)[0];
    inspect(hit ? hit.index : -1);
  });

  const markerGeometry = new THREE.BufferGeometry();
  markerGeometry.setAttribute("position", new THREE.BufferAttribute(new Float32Array(3), 3));
  const marker = new THREE.Points(markerGeometry, new THREE.PointsMaterial({ color: 0xffffff, size: 10, sizeAttenuation: false, depthTest: false }));
  marker.visible = false;
  marker.renderOrder = 1;
  scene.add(marker);

  function inspect(i) {
    info.replaceChildren();
    marker.visible = i >= 0;
    if (i < 0) {
      info.textContent = "No point here.";
      return;
    }
    markerGeometry.attributes.position.array.set(positions.subarray(3 * i, 3 * i + 3));
    markerGeometry.attributes.position.needsUpdate = true;
    const s = segmentsById.get(instance[i]);
    const lines = [
      "Class: " + (semantic[i] >= 0 ? data.class_names[semantic[i]] : "none"),
      "Instance: " + (instance[i] > 0 ? "#" + instance[i] + (s ? " (" + s.class_name + ", score " + s.score.toFixed(2) + ")" : "") : "none"),
      "Confidence: " + confidence[i].toFixed(3),
      "Position: " + [0, 1, 2].map((a) => positions[3 * i + a].toFixed(3)).join(", "),
    ];
    queries.forEach((q) => lines.push("Relevance \u201c" + q.text + "\u201d: " + ((q.values[i] / 255) * q.max).toFixed(3)));
    for (const line of lines) {
      const div = document.createElement("div");
      div.textContent = line;
      info.appendChild(div);
    }
  }
  window.pano3dInspect = inspect;
  window.pano3dSetMode = (mode) => {
    modeSelect.value = mode;
    applyMode(mode);
  };
  window.pano3dSetMinConfidence = setMinConfidence;
  window.pano3dToggleClass = (c) => (hiddenClasses.has(c) ? hiddenClasses.delete(c) : hiddenClasses.add(c), updateVisibility(), shown);
  window.pano3dToggleSegment = (s) => (hiddenSegments.has(s) ? hiddenSegments.delete(s) : hiddenSegments.add(s), updateVisibility(), shown);

  document.getElementById("title").textContent = data.title;

  // "viewer.html#mode=query:0" opens in that colour mode (the app shows a new query this way)
  const requested = new URLSearchParams(window.location.hash.slice(1)).get("mode");
  const initialMode = modes.some(([value]) => value === requested) ? requested : "rgb";
  resize();
  setMinConfidence(0);
  window.pano3dSetMode(initialMode);
  function frame() {
    controls.update();
    renderer.render(scene, camera);
    requestAnimationFrame(frame);
  }
  frame();
  document.body.dataset.ready = "1";
})();
