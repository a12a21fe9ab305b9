// node validate.mjs FILE.glb|FILE.gltf ...: the Khronos glTF-Validator's report of each file, as one
// JSON array on stdout: [{file, errors, warnings, infos, hints, messages: [{code, severity, pointer, message}]}].
// External buffers (.gltf with a relative uri) are read from the file's folder.
import fs from 'fs';
import path from 'path';
import * as validator from 'gltf-validator';

const out = [];
for (const file of process.argv.slice(2)) {
  const dir = path.dirname(file);
  const report = await validator.validateBytes(new Uint8Array(fs.readFileSync(file)), {
    uri: path.basename(file),
    maxIssues: 50,
    externalResourceFunction: (uri) => new Promise((resolve, reject) => {
      try { resolve(new Uint8Array(fs.readFileSync(path.join(dir, decodeURIComponent(uri))))); }
      catch (e) { reject(e.toString()); }
    }),
  });
  const i = report.issues;
  out.push({ file, errors: i.numErrors, warnings: i.numWarnings, infos: i.numInfos, hints: i.numHints,
    messages: i.messages.map((m) => ({ code: m.code, severity: m.severity, pointer: m.pointer, message: m.message })) });
}
console.log(JSON.stringify(out));
