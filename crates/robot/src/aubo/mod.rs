//! The AUBO controller's RPC interface, as the vendor SDK (pyaubo-sdk 0.24.1, `RpcClient`)
//! speaks it: JSON-RPC 2.0 over TCP (port 30004), each message in a [`frame`]; a client
//! ([`client::AuboClient`]) and a controller simulator serving the simulated Aubo i5
//! ([`sim::SimServer`]).
//!
//! What was verified against the SDK, and how: pyaubo-sdk ships only a compiled module
//! (`pyaubo_sdk.cpython-311-x86_64-linux-gnu.so`, no Python source), so its `RpcClient` was
//! pointed at a logging TCP listener and every frame it sent was recorded:
//! - `connect(host, port)` sends `SystemInfo.getInterfaceVersionCode` (no params) before
//!   anything else, and prints the reply decoded as `major.minor.patch` with
//!   code = major * 100000 + minor * 1000 + patch (24000 prints "0.24.0", the SDK's own).
//! - `login(user, password)` sends the text frame `__login__\n{user}\n{token}\n0.24.0\n`
//!   (not JSON); [`login_token`] is the token. The SDK logs in whatever the reply is; the
//!   simulator answers a bad token with a JSON-RPC error and closes the connection.
//! - calls are `{"id":"<18-char string>","jsonrpc":"2.0","method":M[,"params":{...}]}`,
//!   keys sorted; robot calls are prefixed with the robot name: `getRobotNames`,
//!   `getAxisNames` (sent by `getRobotInterface`), `rob1.RobotState.getJointPositions`,
//!   `rob1.RobotState.isSteady`, `rob1.MotionControl.moveJoint` with params
//!   `{"a","blend_radius","duration","q","v"}` (the Python call's `(q, a, v, blend, duration)`),
//!   `rob1.MotionControl.moveLine` with `{"a","blend_radius","duration","pose","v"}`,
//!   `rob1.MotionControl.stopJoint` `{"acc"}`, `rob1.MotionControl.stopMove`
//!   `{"all_tasks","quick"}`, `rob1.MotionControl.getExecId`,
//!   `rob1.MotionControl.getQueueSize`, `rob1.RobotState.getTcpPose` (an array reply).
//! - error replies must carry a negative `code` and a string `message` (the SDK rejects
//!   others with "invalid error response: code (negative number) and message (string) are
//!   required") and raise `AuboException("<method>-<code>: <message>")` in Python.
//!
//! Error codes are the SDK's `AuboErrorCodes` values (read from the module), negated as the
//! SDK requires; `-32601`/`-32700` are JSON-RPC's own "method not found"/"parse error".

pub mod client;
pub mod frame;
pub mod sim;

/// The controller's default RPC port.
pub const DEFAULT_PORT: u16 = 30004;

/// Interface version the SDK 0.24.x reports and expects: 0.24.0.
pub const INTERFACE_VERSION_CODE: i64 = 24000;

/// The SDK version string sent as the login frame's last line.
pub const SDK_VERSION: &str = "0.24.0";

/// Fastest flange speed a line may ask for, m/s: well above any Aubo i5 figure, the bound
/// both the client and the simulator check.
pub const MAX_LINE_SPEED: f64 = 2.0;

/// Largest flange acceleration a line may ask for, m/s^2 (as [`MAX_LINE_SPEED`]).
pub const MAX_LINE_ACCELERATION: f64 = 20.0;

/// Largest deceleration a `stopJoint` may ask for, rad/s^2 (the arm brakes at most at its
/// own joint limit).
pub const MAX_STOP_ACCELERATION: f64 = 1e3;

/// `AuboErrorCodes` of pyaubo-sdk 0.24.1 used here (positive, as the SDK enumerates them;
/// replies carry them negated).
pub mod codes {
    /// AUBO_QUEUE_FULL: the motion queue is full.
    pub const QUEUE_FULL: i64 = 2;
    /// AUBO_INVL_ARGUMENT: a bad parameter, or a target outside the joint limits.
    pub const INVL_ARGUMENT: i64 = 5;
    /// AUBO_NO_ACCESS: not logged in, or a rejected login.
    pub const NO_ACCESS: i64 = 7;
    /// AUBO_IK_NO_SOLU: no inverse-kinematics solution for a Cartesian target.
    pub const IK_NO_SOLU: i64 = 27;
    /// JSON-RPC 2.0 "method not found".
    pub const METHOD_NOT_FOUND: i64 = -32601;
    /// JSON-RPC 2.0 "parse error".
    pub const PARSE_ERROR: i64 = -32700;
    /// JSON-RPC 2.0 "invalid params".
    pub const INVALID_PARAMS: i64 = -32602;
    /// JSON-RPC 2.0 "internal error": the simulator failed while handling a call.
    pub const INTERNAL_ERROR: i64 = -32603;
}

/// What pyaubo-sdk 0.24.1 puts in the login frame for a password: a fixed 20-digit prefix,
/// then one digit per password byte (the byte's count of set bits), then a fixed 50-digit
/// suffix; the user name does not enter it. Worked out from the SDK's login frames for 15
/// passwords (`""`, `"1"`, `"12"`, `"123456"`, `"abc"`, `"ABC"`, ...) and four users, all
/// of which it reproduces; it is an obfuscation, not a secret (it is on the wire in clear).
pub fn login_token(password: &str) -> String {
    const PREFIX: &str = "33535454353536643454";
    const SUFFIX: &str = "43435463466335333566235443434253142434333426365553";
    let mut t = String::with_capacity(PREFIX.len() + password.len() + SUFFIX.len());
    t.push_str(PREFIX);
    for b in password.bytes() {
        t.push(char::from(b'0' + b.count_ones() as u8));
    }
    t.push_str(SUFFIX);
    t
}

/// The body of the login frame the SDK sends.
pub fn login_body(user: &str, password: &str) -> String {
    format!(
        "__login__\n{user}\n{}\n{SDK_VERSION}\n",
        login_token(password)
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn login_token_matches_the_sdk_frames() {
        // Tokens copied from frames pyaubo-sdk 0.24.1 sent (see the module docs).
        assert_eq!(
            login_token("123456"),
            "3353545435353664345433434443435463466335333566235443434253142434333426365553"
        );
        assert_eq!(
            login_token(""),
            "3353545435353664345443435463466335333566235443434253142434333426365553"
        );
        assert_eq!(
            login_token("ABC"),
            "3353545435353664345422343435463466335333566235443434253142434333426365553"
        );
        assert_eq!(
            login_body("aubo", "1234567"),
            "__login__\naubo\n33535454353536643454334344543435463466335333566235443434253142434333426365553\n0.24.0\n"
        );
    }
}
