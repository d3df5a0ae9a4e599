'use strict';
/**
 * Cross-language proof: start an episode, act N steps on a synthetic frame, end it, and print one
 * JSON object on stdout (episode_id, steps, actions, tokens, model). Exit code 1 on any gRPC error.
 *
 *   node episode_demo.js --target localhost:50051 [--steps 5] [--seed 0] [--token T] [--pixel 128]
 */
const { PolicyClient } = require('./policy_client');

function parseArgs(argv) {
  const args = { target: 'localhost:50051', steps: 5, seed: 0, token: undefined, pixel: 128, instruction: 'put the black bowl on the plate' };
  for (let i = 0; i < argv.length; i += 2) {
    const key = argv[i].replace(/^--/, '');
    if (!(key in args)) throw new Error(`unknown flag --${key}; expected one of ${Object.keys(args).join(', ')}`);
    args[key] = ['steps', 'seed', 'pixel'].includes(key) ? Number(argv[i + 1]) : argv[i + 1];
  }
  return args;
}

async function main() {
  const args = parseArgs(process.argv.slice(2));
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
