// Poses for an MR window: orientation from the W3C DeviceOrientation angles or a WebXR viewer
// pose, position from the station the operator placed the window at, and pinhole intrinsics
// from a field of view. Quaternions are [x, y, z, w] and take camera vectors to world vectors,
// as the protocol's poses do. No DOM.

const DEG = Math.PI / 180;

/** The quaternion of a rotation by `radians` about the unit `axis`. */
export function axisAngle(axis, radians) {
  const s = Math.sin(radians / 2);
  return [axis[0] * s, axis[1] * s, axis[2] * s, Math.cos(radians / 2)];
}

/** The product a * b: rotate by b, then by a. */
export function multiply(a, b) {
  const [ax, ay, az, aw] = a;
  const [bx, by, bz, bw] = b;
  return [
    aw * bx + ax * bw + ay * bz - az * by,
    aw * by - ax * bz + ay * bw + az * bx,
    aw * bz + ax * by - ay * bx + az * bw,
    aw * bw - ax * bx - ay * by - az * bz,
  ];
}

/** `q` scaled to unit length. */
export function normalize(q) {
  const n = Math.hypot(...q);
  return q.map((c) => c / n);
}

/** The vector `v` rotated by the unit quaternion `q`. */
export function rotate(q, v) {
  const [x, y, z] = multiply(multiply(q, [v[0], v[1], v[2], 0]), [-q[0], -q[1], -q[2], q[3]]);
  return [x, y, z];
}

const X = [1, 0, 0];
const Y = [0, 1, 0];
const Z = [0, 0, 1];

/**
 * The camera-to-world orientation of a window's rear camera from DeviceOrientation's angles
 * (degrees) and the screen's orientation angle (`screen.orientation.angle`), turned by the
 * station's heading (degrees, counter-clockwise seen from above, about world +y).
 *
 * DeviceOrientation rotates the device frame (x right along the screen, y up along it, z out
 * of the screen) into the Earth frame (x east, y north, z up) by Z(alpha) X(beta) Y(gamma). The
 * rear camera looks along the device's -z with the screen's x right and y up, which is the
 * protocol's camera frame; in landscape the image turns by the screen angle about z. The world
 * is +y up with -z ahead, so the Earth frame enters it turned -90 degrees about x (north
 * becomes -z). Held upright facing the station's heading, the window gives the identity.
 */
export function fromDeviceOrientation({ alpha, beta, gamma }, screenAngle = 0, headingDegrees = 0) {
  const device = multiply(multiply(axisAngle(Z, (alpha ?? 0) * DEG), axisAngle(X, (beta ?? 0) * DEG)), axisAngle(Y, (gamma ?? 0) * DEG));
  const camera = multiply(device, axisAngle(Z, -screenAngle * DEG));
  const world = multiply(axisAngle(X, -90 * DEG), camera);
  return normalize(multiply(axisAngle(Y, headingDegrees * DEG), world));
}

/**
 * A window's station: where the operator placed it, as the page's URL gives it
 * (`station=x,y,z`, `heading=degrees`). The default stands 2.6 m from the dome's centre at eye
 * height 1.3 m, facing it.
 */
export function station(params) {
  const at = (params.get('station') ?? '0,1.3,2.6').split(',').map(Number);
  if (at.length !== 3 || !at.every(Number.isFinite)) throw new Error(`station must be x,y,z in metres, got ${params.get('station')}`);
  const heading = Number(params.get('heading') ?? '0');
  if (!Number.isFinite(heading)) throw new Error(`heading must be degrees, got ${params.get('heading')}`);
  return { position: at, headingDegrees: heading };
}

/** Pinhole intrinsics of a centred camera with vertical field of view `fovYDegrees`. */
export function intrinsics(width, height, fovYDegrees) {
  if (!(fovYDegrees > 1 && fovYDegrees < 179)) throw new Error(`the field of view must be 1 to 179 degrees, got ${fovYDegrees}`);
  const f = height / 2 / Math.tan((fovYDegrees * DEG) / 2);
  return { fx: f, fy: f, cx: width / 2, cy: height / 2 };
}

/**
 * The vertical field of view of a camera whose horizontal one is `fovXDegrees`, for a frame of
 * `width` x `height` (what a browser reports is usually horizontal, where it reports one).
 */
export function verticalFov(fovXDegrees, width, height) {
  return (2 * Math.atan(Math.tan((fovXDegrees * DEG) / 2) * (height / width))) / DEG;
}

/**
 * A WebXR viewer pose (its transform's position and orientation, in a `local` reference space:
 * +y up, -z ahead, as the world is) placed at the station: turned by its heading, then moved to
 * its position.
 */
export function fromViewerPose(transform, place) {
  const turn = axisAngle(Y, place.headingDegrees * DEG);
  const p = transform.position;
  const o = transform.orientation;
  const moved = rotate(turn, [p.x, p.y, p.z]);
  return {
    position: [place.position[0] + moved[0], place.position[1] + moved[1], place.position[2] + moved[2]],
    orientation: normalize(multiply(turn, [o.x, o.y, o.z, o.w])),
  };
}
