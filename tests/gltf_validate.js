// Khronos glTF-Validator (npm package gltf-validator) on one file: prints its JSON report.
// usage: NODE_PATH=<dir>/node_modules node tests/gltf_validate.js FILE.glb
const fs = require('fs');
const validator = require('gltf-validator');
const data = new Uint8Array(fs.readFileSync(process.argv[2]));
validator.validateBytes(data, {maxIssues: 500})
  .then(r => { console.log(JSON.stringify(r)); })
  .catch(e => { console.error(String(e)); process.exit(3); });
