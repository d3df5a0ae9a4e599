'use strict';
/**
 * `npm pack` / `npm publish` hook: copy the repository's proto/ into this package (proto/), so that the
 * packed client carries its own copy and works from any folder. `--clean` removes the copy again
 * (postpack), leaving the repository with one proto only.
 *
 *   node scripts/bundle_proto.js [--clean]
 */
const fs = require('fs');
const path = require('path');

const PACKAGE_DIR = path.resolve(__dirname, '..');
const SOURCE = path.resolve(PACKAGE_DIR, '..', '..', 'proto');
const BUNDLED = path.join(PACKAGE_DIR, 'proto');

if (process.argv.includes('--clean')) {
  fs.rmSync(BUNDLED, { recursive: true, force: true });
} else {
  if (!fs.existsSync(path.join(SOURCE, 'slotvla', 'v1', 'policy.proto'))) {
    process.stderr.write(`bundle_proto: no proto at ${SOURCE}; pack from inside the repository (client/node)\n`);
    process.exit(1);
  }
  fs.rmSync(BUNDLED, { recursive: true, force: true });
  fs.cpSync(SOURCE, BUNDLED, { recursive: true });
}
