// node-mavlink (an independent MAVLink implementation, from npm) against the mavlink codec:
//   node mavlink_interop.js decode FILE   frames in FILE -> one JSON line per frame that
//                                         node-mavlink accepts, then a line of its counters
//   node mavlink_interop.js encode FILE   writes node-mavlink's frames of the messages below
// Run by mavlink_test with NODE_PATH at build/tools/node_modules (.ci/install-deps).
'use strict';
const fs = require('fs');
const { PassThrough } = require('stream');
const {
  MavLinkProtocolV2, MavLinkPacketSplitter, MavLinkPacketParser, minimal, common,
} = require('node-mavlink');

const REGISTRY = { ...minimal.REGISTRY, ...common.REGISTRY };
const [mode, file] = process.argv.slice(2);

if (mode === 'decode') {
  const splitter = new MavLinkPacketSplitter({}, { onCrcError: () => {} });
  const input = new PassThrough();
  const reader = input.pipe(splitter).pipe(new MavLinkPacketParser());
  reader.on('data', (packet) => {
    const clazz = REGISTRY[packet.header.msgid];
    if (!clazz) return;
    const h = packet.header;
    const fields = packet.protocol.data(packet.payload, clazz);
    const out = {};
    for (const f of clazz.FIELDS) {
      const v = fields[f.name];
      out[f.name] = Array.isArray(v) ? v : Number(v);
    }
    console.log(JSON.stringify({ name: clazz.MSG_NAME, seq: h.seq, sysid: h.sysid,
                                 compid: h.compid, fields: out }));
  });
  reader.on('end', () => {
    console.log(JSON.stringify({ valid: splitter.validPackages,
                                 invalid: splitter.invalidPackages }));
  });
  input.end(fs.readFileSync(file));
} else if (mode === 'encode') {
  const proto = new MavLinkProtocolV2(7, 1);  // a flight controller: system 7, autopilot 1
  const hb = new minimal.Heartbeat();
  hb.type = minimal.MavType.QUADROTOR;
  hb.autopilot = minimal.MavAutopilot.PX4;
  hb.baseMode = 129;
  hb.customMode = 393216;
  hb.systemStatus = minimal.MavState.ACTIVE;
  hb.mavlinkVersion = 3;
  const att = new common.Attitude();
  att.timeBootMs = 123456;
  att.roll = 0.25; att.pitch = -0.125; att.yaw = 3.0;
  att.rollspeed = 0.5; att.pitchspeed = -0.75; att.yawspeed = 0;  // trimmed on the wire
  const pos = new common.LocalPositionNed();
  pos.timeBootMs = 99; pos.x = 1.5; pos.y = -2.25; pos.z = -10; pos.vx = 0.5; pos.vy = 0; pos.vz = -0.25;
  const cmd = new common.CommandLong();
  cmd.targetSystem = 1; cmd.targetComponent = 191; cmd.command = 400; cmd.confirmation = 2;
  cmd._param1 = 1; cmd._param2 = 21196;
  const sp = new common.SetPositionTargetLocalNed();
  sp.timeBootMs = 5000; sp.targetSystem = 7; sp.targetComponent = 1;
  sp.coordinateFrame = common.MavFrame.BODY_NED; sp.typeMask = 0x05C7;
  sp.vx = 2; sp.vy = -1; sp.vz = 0.5; sp.yawRate = -0.3;
  const frames = [hb, att, pos, cmd, sp].map((m, i) => proto.serialize(m, 10 + i));
  fs.writeFileSync(file, Buffer.concat(frames));
} else {
  console.error('usage: mavlink_interop.js decode|encode FILE');
  process.exit(2);
}
