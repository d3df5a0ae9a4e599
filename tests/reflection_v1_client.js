'use strict';
/**
 * A `grpc.reflection.v1` client built from the upstream proto (grpc/reflection/v1/reflection.proto as
 * the @grpc/reflection package ships it, not from anything of this project): one stream that lists
 * the services, then asks for the file defining each symbol given. Prints one JSON object:
 * {"services": [...], "files": {symbol: [base64 FileDescriptorProto, ...] | {"error": message}}}.
 *
 *   NODE_PATH=client/node/node_modules node tests/reflection_v1_client.js HOST:PORT TOKEN [SYMBOL ...]
 */
const path = require('path');
const grpc = require('@grpc/grpc-js');
const protoLoader = require('@grpc/proto-loader');

const [target, token, ...symbols] = process.argv.slice(2);
const protoDir = path.join(path.dirname(require.resolve('@grpc/reflection/package.json')), 'build', 'proto');
const definition = protoLoader.loadSync('grpc/reflection/v1/reflection.proto', {
  includeDirs: [protoDir],
  keepCase: true,
  defaults: true,
  oneofs: true,
});
const Reflection = grpc.loadPackageDefinition(definition).grpc.reflection.v1.ServerReflection;
const client = new Reflection(target, grpc.credentials.createInsecure());
const metadata = new grpc.Metadata();
if (token) metadata.set('authorization', `Bearer ${token}`);

const call = client.ServerReflectionInfo(metadata, { deadline: new Date(Date.now() + 20000) });
const answers = [];
call.on('data', (answer) => answers.push(answer));
call.on('error', (err) => {
  process.stderr.write(`reflection v1 failed: code ${err.code}: ${err.details}\n`);
  process.exit(1);
});
call.on('end', () => {
  const [list, ...rest] = answers;
  const out = { services: list.list_services_response.service.map((s) => s.name), files: {} };
  symbols.forEach((symbol, i) => {
    const answer = rest[i];
    out.files[symbol] = answer.error_response
      ? { error: answer.error_response.error_message }
      : answer.file_descriptor_response.file_descriptor_proto.map((b) => Buffer.from(b).toString('base64'));
  });
  process.stdout.write(JSON.stringify(out) + '\n');
  client.close();
});
call.write({ list_services: '' });
for (const symbol of symbols) call.write({ file_containing_symbol: symbol });
call.end();
