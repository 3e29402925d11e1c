// maskgrasp demo page logic (service/static/index.html): sends the picked image and the prompt to
// POST /grasp as multipart/form-data, draws the ranked rectangles on a canvas over the image and
// shows the JSON. Plain browser JavaScript, no build step, no external resources.
//
// Grasp convention (maskgrasp/geometry.py): centre (x column, y row) in original-image pixels,
// width = opening along the closing axis, height = jaw size, angle_rad counter-clockwise as
// displayed, so the closing axis is (cos a, -sin a) on screen.
"use strict";

const COLOURS = {
  bestJaw: "rgb(255, 40, 40)",
  bestOpening: "rgb(255, 220, 0)",
  otherJaw: "rgb(40, 120, 255)",
  otherOpening: "rgb(0, 230, 230)",
};

const form = document.getElementById("grasp-form");
const dropZone = document.getElementById("drop-zone");
const imageInput = document.getElementById("image-input");
const dropHint = document.getElementById("drop-hint");
const promptInput = document.getElementById("prompt-input");
const topKInput = document.getElementById("top-k-input");
const attentionInput = document.getElementById("attention-input");
const depthInput = document.getElementById("depth-input");
const apiKeyInput = document.getElementById("api-key-input");
const submitButton = document.getElementById("submit-button");
const statusLine = document.getElementById("status");
const errorBox = document.getElementById("error");
const canvas = document.getElementById("result-canvas");
const summary = document.getElementById("summary");
const graspList = document.getElementById("grasp-list");
const jsonOutput = document.getElementById("json-output");
const attentionSection = document.getElementById("attention-section");
const attentionImage = document.getElementById("attention-image");

let pickedFile = null;
let pickedBitmap = null;

function updateSubmitState() {
  submitButton.disabled = !(pickedBitmap && promptInput.value.trim());
}

function showError(message) {
  errorBox.textContent = message;
  errorBox.hidden = !message;
}

async function useFile(file) {
  showError("");
  if (!file || !file.type.startsWith("image/")) {
    showError("That is not an image file.");
    return;
  }
  try {
    pickedBitmap = await createImageBitmap(file);
  } catch (error) {
    pickedBitmap = null;
    showError(`The browser cannot read this image: ${error}`);
    updateSubmitState();
    return;
  }
  pickedFile = file;
  dropHint.textContent = `${file.name} (${pickedBitmap.width}×${pickedBitmap.height})`;
  drawScene([]);
  graspList.replaceChildren();
  summary.textContent = "";
  updateSubmitState();
}

// The service answers one prompt either flat ({grasps, found, ...}) or as results[0].
function firstResult(body) {
  if (Array.isArray(body.results) && body.results.length > 0) return body.results[0];
  return body;
}

function graspGeometry(grasp) {
  const centre = grasp.center || grasp.centre || { x: grasp.x, y: grasp.y };
  const width = grasp.width ?? grasp.w;
  const height = grasp.height ?? grasp.h;
  const angle = grasp.angle_rad ?? ((grasp.angle_deg ?? 0) * Math.PI) / 180;
  let corners = grasp.corners;
  if (!Array.isArray(corners) || corners.length !== 4) {
    // Same corner order as geometry.corners: 0→1 and 2→3 opening edges, 1→2 and 3→0 jaws.
    const closing = [Math.cos(angle), -Math.sin(angle)];
    const jaw = [Math.sin(angle), Math.cos(angle)];
    const signs = [[-1, -1], [1, -1], [1, 1], [-1, 1]];
    corners = signs.map(([along, across]) => [
      centre.x + (along * width * closing[0]) / 2 + (across * height * jaw[0]) / 2,
      centre.y + (along * width * closing[1]) / 2 + (across * height * jaw[1]) / 2,
    ]);
  }
  return { centre, width, height, angle, corners };
}

function strokeEdge(context, from, to, colour, lineWidth) {
  context.strokeStyle = colour;
  context.lineWidth = lineWidth;
  context.beginPath();
  context.moveTo(from[0], from[1]);
  context.lineTo(to[0], to[1]);
  context.stroke();
}

function drawScene(grasps) {
  if (!pickedBitmap) return;
  canvas.width = pickedBitmap.width;
  canvas.height = pickedBitmap.height;
  const context = canvas.getContext("2d");
  context.drawImage(pickedBitmap, 0, 0);
  const thin = Math.max(1, Math.round(Math.max(canvas.width, canvas.height) / 320));
  context.lineCap = "round";
  context.font = `bold ${Math.max(10, 4 * thin + 8)}px system-ui, sans-serif`;
  context.textAlign = "center";
  context.textBaseline = "middle";
  // Worst first, so rank 1 ends on top.
  for (let index = grasps.length - 1; index >= 0; index -= 1) {
    const { centre, corners } = graspGeometry(grasps[index]);
    const best = index === 0;
    const openingWidth = best ? 2 * thin : thin;
    const openingColour = best ? COLOURS.bestOpening : COLOURS.otherOpening;
    const jawColour = best ? COLOURS.bestJaw : COLOURS.otherJaw;
    strokeEdge(context, corners[0], corners[1], openingColour, openingWidth);
    strokeEdge(context, corners[2], corners[3], openingColour, openingWidth);
    strokeEdge(context, corners[1], corners[2], jawColour, 2 * openingWidth + 1);
    strokeEdge(context, corners[3], corners[0], jawColour, 2 * openingWidth + 1);
    const label = String(grasps[index].rank ?? index + 1);
    const box = context.measureText(label).width + 2 * thin + 4;
    context.fillStyle = "black";
    context.fillRect(centre.x - box / 2, centre.y - box / 2, box, box);
    context.fillStyle = "white";
    context.fillText(label, centre.x, centre.y);
  }
}

function formatNumber(value, digits) {
  return typeof value === "number" ? value.toFixed(digits) : "—";
}

function listGrasps(grasps) {
  const items = grasps.map((grasp, index) => {
    const { centre, width, height, angle } = graspGeometry(grasp);
    const item = document.createElement("li");
    item.className = "grasp";
    item.dataset.rank = String(grasp.rank ?? index + 1);
    item.textContent =
      `score ${formatNumber(grasp.score, 3)} · centre (${formatNumber(centre.x, 1)}, ` +
      `${formatNumber(centre.y, 1)}) px · opening ${formatNumber(width, 1)} px · ` +
      `jaw ${formatNumber(height, 1)} px · angle ${formatNumber((angle * 180) / Math.PI, 1)}°`;
    if (grasp.pose || grasp.pose_status) {
      const pose = document.createElement("div");
      pose.className = "pose";
      if (grasp.pose) {
        const { position, orientation } = grasp.pose;
        pose.textContent =
          `camera frame (m): x ${formatNumber(position.x, 3)}, y ${formatNumber(position.y, 3)}, ` +
          `z ${formatNumber(position.z, 3)} · quaternion (${formatNumber(orientation.x, 3)}, ` +
          `${formatNumber(orientation.y, 3)}, ${formatNumber(orientation.z, 3)}, ` +
          `${formatNumber(orientation.w, 3)}) · opening ${formatNumber(grasp.pose.opening_m, 3)} m`;
      } else {
        pose.textContent = `no 3D pose: ${grasp.pose_status}`;
      }
      item.append(pose);
    }
    return item;
  });
  graspList.replaceChildren(...items);
}

function buildForm() {
  const data = new FormData();
  data.append("image", pickedFile, pickedFile.name);
  data.append("prompt", promptInput.value.trim());
  if (topKInput.value) data.append("top_k", topKInput.value);
  if (depthInput.files.length > 0) {
    data.append("depth", depthInput.files[0], depthInput.files[0].name);
    for (const name of ["fx", "fy", "cx", "cy", "depth_scale"]) {
      const value = form.elements[name].value;
      if (value !== "") data.append(name, value);
    }
  }
  return data;
}

// Kept in the page only (never stored): sent as X-API-Key when the service is configured with one.
function requestHeaders() {
  const key = apiKeyInput.value.trim();
  return key ? { "X-API-Key": key } : {};
}

async function errorMessage(response) {
  try {
    const body = await response.json();
    if (body && body.error) return `${response.status} ${body.error.code}: ${body.error.message}`;
    return `${response.status}: ${JSON.stringify(body)}`;
  } catch {
    return `${response.status} ${response.statusText}`;
  }
}

async function fetchAttention() {
  const data = buildForm();
  data.append("attention", "true");
  const response = await fetch("grasp/visualize", {
    method: "POST",
    body: data,
    headers: requestHeaders(),
  });
  if (!response.ok) throw new Error(`attention picture: ${await errorMessage(response)}`);
  const picture = await response.blob();
  if (attentionImage.src) URL.revokeObjectURL(attentionImage.src);
  attentionImage.src = URL.createObjectURL(picture);
  attentionSection.hidden = false;
}

async function submit(event) {
  event.preventDefault();
  if (!pickedFile) return;
  showError("");
  submitButton.disabled = true;
  statusLine.textContent = "Detecting…";
  const started = performance.now();
  try {
    const response = await fetch("grasp", {
      method: "POST",
      body: buildForm(),
      headers: requestHeaders(),
    });
    if (!response.ok) {
      const message = await errorMessage(response);
      jsonOutput.textContent = message;
      throw new Error(message);
    }
    const body = await response.json();
    jsonOutput.textContent = JSON.stringify(body, null, 2);
    const result = firstResult(body);
    const grasps = Array.isArray(result.grasps) ? result.grasps : [];
    drawScene(grasps);
    listGrasps(grasps);
    const found = result.found === undefined ? "" : result.found ? "target found" : "target not found";
    const presence = typeof result.presence === "number" ? ` (presence ${result.presence.toFixed(2)})` : "";
    summary.textContent = `${grasps.length} grasp(s) · ${found}${presence}`;
    statusLine.textContent = `Done in ${Math.round(performance.now() - started)} ms.`;
    if (attentionInput.checked) await fetchAttention();
    else attentionSection.hidden = true;
  } catch (error) {
    statusLine.textContent = "";
    showError(error.message || String(error));
  } finally {
    updateSubmitState();
  }
}

imageInput.addEventListener("change", () => useFile(imageInput.files[0]));
promptInput.addEventListener("input", updateSubmitState);
form.addEventListener("submit", submit);
for (const name of ["dragenter", "dragover"]) {
  dropZone.addEventListener(name, (event) => {
    event.preventDefault();
    dropZone.classList.add("dragging");
  });
}
for (const name of ["dragleave", "drop"]) {
  dropZone.addEventListener(name, () => dropZone.classList.remove("dragging"));
}
dropZone.addEventListener("drop", (event) => {
  event.preventDefault();
  const file = event.dataTransfer.files[0];
  if (file) useFile(file);
});
dropZone.addEventListener("keydown", (event) => {
  if (event.key === "Enter" || event.key === " ") imageInput.click();
});
