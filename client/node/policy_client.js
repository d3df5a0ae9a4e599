'use strict';
/**
 * Node.js client of slotvla.v1.PolicyService, built from proto/slotvla/v1/policy.proto at run time
 * (no generated code): the proto stays the one source of truth for every language. The packed package
 * carries its own copy of the proto (copied in at `npm pack`); inside the repository the client reads
 * the repository's.
 *
 *   const { PolicyClient } = require('./policy_client');
 *   const client = new PolicyClient('localhost:50051', { token, timeoutMs: 10000 });
 *   const ep = await client.startEpisode('put the bowl on the plate', { seed: 0 });
 *   const answer = await client.act(ep.episode_id, 0, [{ camera: 'agentview', rgb, height, width }], proprio);
 *   await client.endEpisode(ep.episode_id);
 *
 * Images are upright RGB, row-major (H, W, 3) bytes (Buffer or Uint8Array), sent as RAW_RGB8.
 * Every call of an episode carries `slotvla-episode: <id>` (the id is chosen here before StartEpisode),
 * so a load balancer that hashes on it keeps the episode on one replica (deploy/balancer/nginx.conf).
 */
const crypto = require('crypto');
const fs = require('fs');
const path = require('path');
const grpc = require('@grpc/grpc-js');
const protoLoader = require('@grpc/proto-loader');

const PROTO_FILE = 'slotvla/v1/policy.proto';
const EPISODE_KEY = 'slotvla-episode'; // as slotvla_client.routing.EPISODE_KEY
// next to this file first (an installed package), then the repository's proto/ (client/node in a checkout)
const PROTO_ROOTS = [path.join(__dirname, 'proto'), path.resolve(__dirname, '..', '..', 'proto')];

function findProtoRoot() {
  const root = PROTO_ROOTS.find((dir) => fs.existsSync(path.join(dir, PROTO_FILE)));
  if (root === undefined) {
    throw new Error(`${PROTO_FILE} is in none of ${PROTO_ROOTS.join(', ')}: install the packed package (npm pack) or run from the repository`);
  }
  return root;
}
const PROTO_ROOT = findProtoRoot();

function loadService() {
  const definition = protoLoader.loadSync(PROTO_FILE, {
    includeDirs: [PROTO_ROOT],
    keepCase: true, // field names exactly as in the proto (episode_id, not episodeId)
    longs: Number, // uint64 step and params fit in a double for any real episode
    enums: String,
    defaults: true,
  });
  return grpc.loadPackageDefinition(definition).slotvla.v1.PolicyService;
}

class PolicyClient {
  /**
   * @param {string} target "host:port"
   * @param {{token?: string, rootCert?: Buffer, timeoutMs?: number}} options
   */
  constructor(target, options = {}) {
    const Service = loadService();
    const creds = options.rootCert ? grpc.credentials.createSsl(options.rootCert) : grpc.credentials.createInsecure();
    this.stub = new Service(target, creds);
    this.timeoutMs = options.timeoutMs ?? 10000;
    this.metadata = new grpc.Metadata();
    if (options.token) this.metadata.set('authorization', `Bearer ${options.token}`);
  }

  /**
   * One unary call with the deadline and token (and `episodeId`'s routing key); rejects with the gRPC
   * error (code, details).
   */
  call(method, request, episodeId) {
    let metadata = this.metadata;
    if (episodeId !== undefined) {
      metadata = this.metadata.clone();
      metadata.set(EPISODE_KEY, episodeId);
    }
    return new Promise((resolve, reject) => {
      const deadline = new Date(Date.now() + this.timeoutMs);
      this.stub[method](request, metadata, { deadline }, (err, response) => (err ? reject(err) : resolve(response)));
    });
  }

  modelInfo() {
    return this.call('GetModelInfo', {});
  }

  /** -> StartEpisodeResponse {episode_id, seed, model_info, idle_ttl_s} */
  startEpisode(instruction, { seed, episodeId } = {}) {
    // the id is chosen here, so a balancer routes this first call where the episode's later calls go
    const request = { instruction, episode_id: episodeId ?? crypto.randomUUID().replaceAll('-', '') };
    if (seed !== undefined) request.seed = seed;
    return this.call('StartEpisode', request, request.episode_id);
  }

  /**
   * One step. images: [{camera, rgb, height, width}] with rgb the (H, W, 3) bytes; proprio: numbers.
   * -> ActResponse {episode_id, step, action: {values, tokens, timing, explanation}, replayed}
   */
  act(episodeId, step, images, proprio, wantExplanation = false) {
    return this.call('Act', {
      episode_id: episodeId,
      step,
      observation: {
        images: images.map((im) => ({
          camera: im.camera,
          encoding: 'RAW_RGB8',
          height: im.height,
          width: im.width,
          data: Buffer.from(im.rgb),
        })),
        proprio: Array.from(proprio),
      },
      want_explanation: wantExplanation,
    }, episodeId);
  }

  /** -> EndEpisodeResponse {steps} */
  endEpisode(episodeId) {
    return this.call('EndEpisode', { episode_id: episodeId }, episodeId);
  }

  close() {
    this.stub.close();
  }
}

module.exports = { PolicyClient, loadService, EPISODE_KEY, PROTO_ROOT, PROTO_FILE };
