#!/usr/bin/env node
'use strict';
/**
 * Cross-language proof: start an episode, act N steps on a synthetic frame, end it, and print one
 * JSON object on stdout (episode_id, steps, actions, tokens, model). Exit code 1 on any gRPC error,
 * 2 on a bad flag (the message names the flag and what it takes).
 *
 *   node episode_demo.js --target localhost:50051 [--steps 5] [--seed 0] [--token T] [--pixel 128]
 *   npx slotvla-episode-demo --target localhost:50051    (the packed package installed)
 */
const { PolicyClient } = require('./policy_client');

// flag -> [what it takes, check]; numbers are whole and inside the range the server and the frame accept
const INTEGER_FLAGS = {
  steps: ['a whole number of steps from 1 to 100000', (n) => n >= 1 && n <= 100000],
  seed: ['a whole number from 0 to 4294967295 (uint32)', (n) => n >= 0 && n <= 4294967295],
  pixel: ['a grey level from 0 to 255', (n) => n >= 0 && n <= 255],
};

class UsageError extends Error {}

function parseArgs(argv) {
  const args = { target: 'localhost:50051', steps: 5, seed: 0, token: undefined, pixel: 128, instruction: 'put the black bowl on the plate' };
  for (let i = 0; i < argv.length; i += 2) {
    const key = argv[i].replace(/^--/, '');
    if (!argv[i].startsWith('--') || !(key in args)) {
      throw new UsageError(`unknown flag ${argv[i]}; expected one of ${Object.keys(args).map((k) => `--${k}`).join(', ')}`);
    }
    const value = argv[i + 1];
    if (value === undefined || value.startsWith('--')) throw new UsageError(`--${key} needs a value`);
    if (key in INTEGER_FLAGS) {
      const [expected, inRange] = INTEGER_FLAGS[key];
      // Number('') is 0 and Number('1e3') is 1000: only plain digits count
      const n = /^[0-9]+$/.test(value.trim()) ? Number(value) : NaN;
      if (!Number.isSafeInteger(n) || !inRange(n)) throw new UsageError(`--${key} takes ${expected}, got '${value}'`);
      args[key] = n;
    } else {
      if (value.trim() === '') throw new UsageError(`--${key} takes a non-empty string, got ''`);
      args[key] = value;
    }
  }
  return args;
}

async function main() {
  let args;
  try {
    args = parseArgs(process.argv.slice(2));
  } catch (err) {
    if (!(err instanceof UsageError)) throw err;
    process.stderr.write(`episode_demo: ${err.message}\n`);
    process.exit(2);
  }
  const client = new PolicyClient(args.target, { token: args.token, timeoutMs: 30000 });
  try {
    const started = await client.startEpisode(args.instruction, { seed: args.seed });
    const info = started.model_info;
    const size = info.image_size;
    // every camera sees the same flat grey frame; proprio is zeros (both as the Python test sends)
    const rgb = Buffer.alloc(size * size * 3, args.pixel);
    const images = info.cameras.map((camera) => ({ camera, rgb, height: size, width: size }));
    const proprio = new Array(info.proprio_dim).fill(0);
    const actions = [];
    let tokens = null;
    for (let step = 0; step < args.steps; step += 1) {
      const answer = await client.act(started.episode_id, step, images, proprio);
      actions.push(answer.action.values);
      tokens = answer.action.tokens;
    }
    const ended = await client.endEpisode(started.episode_id);
    process.stdout.write(
      JSON.stringify({ episode_id: started.episode_id, steps: ended.steps, actions, tokens, variant: info.variant, visual_tokens_per_step: info.visual_tokens_per_step }) + '\n',
    );
  } finally {
    client.close();
  }
}

main().catch((err) => {
  process.stderr.write(`episode_demo failed: ${err.code !== undefined ? `code ${err.code}: ` : ''}${err.details || err.message}\n`);
  process.exit(1);
});
