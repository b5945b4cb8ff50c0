// The API's reference from its own OpenAPI document: paths, methods, parameters and bodies.
"use strict";
(async () => {
  const root = document.getElementById("ops");
  const spec = await (await fetch("/openapi.json")).json();
  const esc = (s) => String(s ?? "").replace(/[&<>"]/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;" })[c]);
  const ref = (schema) => (schema && schema.$ref ? schema.$ref.split("/").pop() : schema ? JSON.stringify(schema) : "");
  const parts = [];
  for (const [path, ops] of Object.entries(spec.paths)) {
    for (const [method, op] of Object.entries(ops)) {
      const params = (op.parameters || []).map((p) => esc(p.name) + " (" + esc(p.in) + (p.required ? ", required" : "") + ")").join(", ");
      const body = op.requestBody ? ref(Object.values(op.requestBody.content)[0].schema) : "";
      const codes = Object.keys(op.responses || {}).join(" ");
      parts.push("<div class='op'><span class='method'>" + esc(method.toUpperCase()) + "</span> <code>" + esc(path) + "</code> — " +
        esc(op.summary || "") + (params ? "<br>parameters: " + params : "") + (body ? "<br>body: " + esc(body) : "") +
        "<br>responses: " + esc(codes) + (op.description ? "<pre>" + esc(op.description) + "</pre>" : "") + "</div>");
    }
  }
  const schemas = Object.entries((spec.components || {}).schemas || {}).map(([name, s]) =>
    "<div class='op'><b id='" + esc(name) + "'>" + esc(name) + "</b><pre>" + esc(JSON.stringify(s.properties || s, null, 1)) + "</pre></div>");
  root.innerHTML = parts.join("") + "<h2>Schemas</h2>" + schemas.join("");
})();
