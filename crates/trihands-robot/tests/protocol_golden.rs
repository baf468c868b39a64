//! The CAN codec against frames and values produced by the vendor SDK (fixtures/robot/can_golden.json,
//! from gen_can_golden.py), and proptest round trips of every message type.

use proptest::prelude::*;
use serde::Deserialize;
use serde_json::Value;
use trihands_robot::protocol::*;

#[derive(Deserialize)]
struct Golden {
    encode: Vec<EncodeCase>,
    decode: Vec<DecodeCase>,
    firmware: Firmware,
}

#[derive(Deserialize)]
struct Frame {
    id: u16,
    extended: bool,
    dlc: u8,
    data: String,
}

#[derive(Deserialize)]
struct EncodeCase {
    call: String,
    args: Vec<Value>,
    frames: Vec<Frame>,
    refused: Option<String>,
}

#[derive(Deserialize)]
struct DecodeCase {
    id: u16,
    data: String,
    values: serde_json::Map<String, Value>,
    sdk_dropped: bool,
}

#[derive(Deserialize)]
struct Firmware {
    chunks: Vec<String>,
    version: String,
}

fn golden() -> Golden {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures/robot/can_golden.json");
    serde_json::from_str(&std::fs::read_to_string(path).expect("can_golden.json")).expect("parse")
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn unhex(s: &str) -> [u8; 8] {
    let mut d = [0u8; 8];
    for (i, b) in d.iter_mut().enumerate() {
        *b = u8::from_str_radix(&s[2 * i..2 * i + 2], 16).expect("hex");
    }
    d
}

/// The Rust commands for one SDK call, or `Err` when Rust refuses the arguments.
fn commands(call: &str, args: &[Value]) -> Result<Vec<Command>, String> {
    let int = |i: usize| -> Result<i64, String> {
        args.get(i).and_then(Value::as_i64).ok_or_else(|| format!("arg {i} is not an integer"))
    };
    let u8a = |i: usize| -> Result<u8, String> { u8::try_from(int(i)?).map_err(|e| e.to_string()) };
    let u16a = |i: usize| -> Result<u16, String> { u16::try_from(int(i)?).map_err(|e| e.to_string()) };
    let i32a = |i: usize| -> Result<i32, String> { i32::try_from(int(i)?).map_err(|e| e.to_string()) };
    let f = |i: usize| -> Result<f64, String> { args.get(i).and_then(Value::as_f64).ok_or("not a number".into()) };
    let e = |e: ProtocolError| e.to_string();
    let flag = |v: u8| match v {
        0 => Ok(false),
        0xAE => Ok(true),
        _ => Err(format!("flag {v}")),
    };
    let select = |m: u8| match m {
        1..=6 => Ok(MotorSelect::Joint(m)),
        7 => Ok(MotorSelect::Seven),
        0xFF => Ok(MotorSelect::AllIncludingGripper),
        _ => Err(format!("motor {m}")),
    };
    let motion1 = |a: u8, b: u8, c: u8| -> Result<Command, String> {
        Ok(Command::MotionCtrl1 {
            emergency_stop: EmergencyStop::from_u8(a, 0x150, "emergency_stop").map_err(e)?,
            trajectory: b,
            drag_teach: c,
            trajectory_index: 0,
            name_index: 0,
            crc16: 0,
        })
    };
    Ok(match call {
        "JointCtrl" => vec![
            Command::Joint12 { j1_mdeg: i32a(0)?, j2_mdeg: i32a(1)? },
            Command::Joint34 { j3_mdeg: i32a(2)?, j4_mdeg: i32a(3)? },
            Command::Joint56 { j5_mdeg: i32a(4)?, j6_mdeg: i32a(5)? },
        ],
        "EndPoseCtrl" => vec![
            Command::EndPoseXY { x_um: i32a(0)?, y_um: i32a(1)? },
            Command::EndPoseZRx { z_um: i32a(2)?, rx_mdeg: i32a(3)? },
            Command::EndPoseRyRz { ry_mdeg: i32a(4)?, rz_mdeg: i32a(5)? },
        ],
        "MotionCtrl_1" => vec![motion1(u8a(0)?, u8a(1)?, u8a(2)?)?],
        "EmergencyStop" => vec![motion1(u8a(0)?, 0, 0)?],
        "MotionCtrl_2" => vec![Command::MotionCtrl2 {
            control_mode: ControlMode::from_u8(u8a(0)?, 0x151, "control_mode").map_err(e)?,
            move_mode: MoveMode::from_u8(u8a(1)?, 0x151, "move_mode").map_err(e)?,
            speed_percent: u8a(2)?,
            mit_mode: MitMode::from_u8(u8a(3)?, 0x151, "mit_mode").map_err(e)?,
            residence_time_s: if args.len() > 4 { u8a(4)? } else { 0 },
            installation: InstallationPose::from_u8(if args.len() > 5 { u8a(5)? } else { 0 }, 0x151, "install")
                .map_err(e)?,
        }],
        "GripperCtrl" => vec![Command::Gripper {
            stroke_um: i32a(0)?,
            effort_mnm: u16::try_from(int(1)?).map_err(|x| x.to_string())?,
            code: GripperCode::from_u8(u8a(2)?, 0x159, "code").map_err(e)?,
            set_zero: flag(u8a(3)?)?,
        }],
        "JointMitCtrl" => {
            vec![Command::Mit(MitCommand::from_si(u8a(0)?, f(1)?, f(2)?, f(3)?, f(4)?, f(5)?).map_err(e)?)]
        }
        "MasterSlaveConfig" => vec![Command::MasterSlaveConfig {
            linkage: Linkage::from_u8(u8a(0)?, 0x470, "linkage").map_err(e)?,
            feedback_offset: IdOffset::from_u8(u8a(1)?, 0x470, "fb").map_err(e)?,
            control_offset: IdOffset::from_u8(u8a(2)?, 0x470, "ctrl").map_err(e)?,
            linkage_offset: IdOffset::from_u8(u8a(3)?, 0x470, "link").map_err(e)?,
        }],
        "EnableArm" => vec![Command::MotorEnable { motor: select(u8a(0)?)?, enable: true }],
        "DisableArm" => vec![Command::MotorEnable { motor: select(u8a(0)?)?, enable: false }],
        "SearchMotorMaxAngleSpdAccLimit" => vec![Command::QueryMotorLimits {
            motor: u8a(0)?,
            content: LimitQuery::from_u8(u8a(1)?, 0x472, "content").map_err(e)?,
        }],
        "JointConfig" => vec![Command::JointConfig {
            motor: u8a(0)?,
            set_zero: flag(u8a(1)?)?,
            accel_valid: flag(u8a(2)?)?,
            max_accel_centirad_s2: u16::try_from(int(3)?).map_err(|x| x.to_string())?,
            clear_error: flag(u8a(4)?)?,
        }],
        "SearchPiperFirmwareVersion" => vec![Command::FirmwareQuery],
        "PiperInit" => {
            let mut v = Vec::new();
            for content in [LimitQuery::AngleAndMaxSpeed, LimitQuery::MaxAcceleration] {
                for motor in 1..=6 {
                    v.push(Command::QueryMotorLimits { motor, content });
                }
            }
            v.push(Command::FirmwareQuery);
            v
        }
        "MotorAngleLimitMaxSpdSet" => vec![Command::MotorLimitsSet {
            motor: u8a(0)?,
            max_angle_ddeg: i16::try_from(int(1)?).map_err(|x| x.to_string())?,
            min_angle_ddeg: i16::try_from(int(2)?).map_err(|x| x.to_string())?,
            max_speed_raw: u16a(3)?,
        }],
        "MotorMaxSpdSet" => vec![Command::MotorLimitsSet {
            motor: u8a(0)?,
            max_angle_ddeg: UNCHANGED_ANGLE_DDEG,
            min_angle_ddeg: UNCHANGED_ANGLE_DDEG,
            max_speed_raw: u16a(1)?,
        }],
        "SearchAllMotorMaxAngleSpd" => {
            (1..=6).map(|motor| Command::QueryMotorLimits { motor, content: LimitQuery::AngleAndMaxSpeed }).collect()
        }
        "ArmParamEnquiryAndConfig" => vec![Command::ParamQueryConfig {
            query: ParamQuery::from_u8(u8a(0)?, 0x477, "query").map_err(e)?,
            reset: ParamReset::from_u8(u8a(1)?, 0x477, "reset").map_err(e)?,
            feedback_48x: PeriodicFeedback48x::from_u8(u8a(2)?, 0x477, "48x").map_err(e)?,
            end_load_valid: flag(u8a(3)?)?,
            end_load: EndLoad::from_u8(u8a(4)?, 0x477, "load").map_err(e)?,
        }],
        "EndSpdAndAccParamSet" => vec![Command::EndVelAccSet(EndVelAcc {
            max_linear_vel_mm_s: u16a(0)?,
            max_angular_vel_mrad_s: u16a(1)?,
            max_linear_acc_mm_s2: u16a(2)?,
            max_angular_acc_mrad_s2: u16a(3)?,
        })],
        "CrashProtectionConfig" => {
            vec![Command::CollisionLevelsSet { levels: [u8a(0)?, u8a(1)?, u8a(2)?, u8a(3)?, u8a(4)?, u8a(5)?] }]
        }
        "GripperTeachingPendantParamConfig" => vec![Command::GripperTeachParamsSet(GripperTeachParams {
            teach_stroke_percent: u8a(0)?,
            max_stroke_mm: u8a(1)?,
            teach_friction: u8a(2)?,
        })],
        "MoveCAxisUpdateCtrl" => {
            vec![Command::MoveCPoint { point: MoveCPoint::from_u8(u8a(0)?, 0x158, "point").map_err(e)? }]
        }
        "ReqMasterArmMoveToHome" => vec![Command::MasterArmHome {
            mode: match u8a(0)? {
                0 => MasterHomeMode::RestoreLinkage,
                1 => MasterHomeMode::LeaderHomes,
                2 => MasterHomeMode::BothHome,
                m => return Err(format!("home mode {m}")),
            },
        }],
        other => return Err(format!("no mapping for SDK call {other}")),
    })
}

#[test]
fn every_encode_case_is_byte_exact_with_the_sdk() {
    let g = golden();
    assert!(g.encode.len() >= 86);
    for id in [0x474, 0x477, 0x479, 0x47A, 0x47D, 0x158, 0x191] {
        assert!(g.encode.iter().any(|c| c.frames.iter().any(|f| f.id == id)), "no golden frame for 0x{id:03X}");
    }
    for case in &g.encode {
        let ours = commands(&case.call, &case.args)
            .and_then(|cmds| cmds.iter().map(|c| c.encode().map_err(|e| e.to_string())).collect::<Result<Vec<_>, _>>());
        match (&case.refused, ours) {
            (Some(_), Err(_)) => {}
            (Some(why), Ok(frames)) => {
                panic!("{} {:?}: SDK refused ({why}) but we sent {frames:?}", case.call, case.args)
            }
            (None, Err(e)) => panic!("{} {:?}: we refused ({e}) but the SDK sent frames", case.call, case.args),
            (None, Ok(frames)) => {
                assert_eq!(frames.len(), case.frames.len(), "{} {:?}", case.call, case.args);
                for (ours, sdk) in frames.iter().zip(&case.frames) {
                    assert!(!sdk.extended);
                    assert_eq!((ours.id, ours.dlc), (sdk.id, sdk.dlc), "{} {:?}", case.call, case.args);
                    assert_eq!(hex(ours.payload()), sdk.data, "{} {:?} id {:03X}", case.call, case.args, sdk.id);
                    // Whatever we encode decodes back to the same command.
                    let back = Command::decode(ours).expect("decode own frame");
                    assert_eq!(back.encode().expect("re-encode"), *ours);
                }
            }
        }
    }
}

fn num(v: &serde_json::Map<String, Value>, k: &str) -> f64 {
    v.get(k).and_then(Value::as_f64).unwrap_or_else(|| panic!("missing {k}"))
}

/// Frames our decoder refuses although the SDK accepts them (documented as stricter).
const STRICTER: &[(u16, &str)] = &[(0x159, "ffffffff1388038e")]; // set_zero byte 0x8E is neither 0 nor 0xAE

#[test]
fn every_decode_case_gives_the_sdk_values() {
    let g = golden();
    for case in &g.decode {
        let frame = CanFrame::new(case.id, unhex(&case.data));
        let got = Feedback::decode(&frame);
        if case.sdk_dropped {
            assert!(matches!(got, Err(ProtocolError::OutOfRange { .. })), "{frame}: SDK dropped it, we got {got:?}");
            continue;
        }
        if STRICTER.contains(&(case.id, case.data.as_str())) {
            assert!(matches!(got, Err(ProtocolError::OutOfRange { .. })), "{frame}: {got:?}");
            continue;
        }
        let v = &case.values;
        let fb = got.unwrap_or_else(|e| panic!("{frame}: {e}"));
        let f = |x: i64| x as f64;
        match fb {
            Feedback::ArmStatus {
                control_mode,
                status,
                move_mode,
                teach_state,
                motion_not_reached,
                trajectory_point,
                error_code,
            } => {
                assert_eq!(f(control_mode.to_u8().into()), num(v, "ctrl_mode"));
                assert_eq!(f(status.to_u8().into()), num(v, "arm_status"));
                assert_eq!(f(move_mode.to_u8().into()), num(v, "mode_feed"));
                assert_eq!(f(teach_state.into()), num(v, "teach_status"));
                assert_eq!(f(i64::from(motion_not_reached)), num(v, "motion_status"));
                assert_eq!(f(trajectory_point.into()), num(v, "trajectory_num"));
                assert_eq!(f(error_code.into()), num(v, "err_code"));
            }
            Feedback::EndPoseXY { x_um, y_um } => {
                assert_eq!((f(x_um.into()), f(y_um.into())), (num(v, "X_axis"), num(v, "Y_axis")));
            }
            Feedback::EndPoseZRx { z_um, rx_mdeg } => {
                assert_eq!((f(z_um.into()), f(rx_mdeg.into())), (num(v, "Z_axis"), num(v, "RX_axis")));
            }
            Feedback::EndPoseRyRz { ry_mdeg, rz_mdeg } => {
                assert_eq!((f(ry_mdeg.into()), f(rz_mdeg.into())), (num(v, "RY_axis"), num(v, "RZ_axis")));
            }
            Feedback::Joint12 { j1_mdeg: a, j2_mdeg: b }
            | Feedback::Joint34 { j3_mdeg: a, j4_mdeg: b }
            | Feedback::Joint56 { j5_mdeg: a, j6_mdeg: b } => {
                let k = usize::from(case.id - 0x2A5) * 2 + 1;
                assert_eq!(f(a.into()), num(v, &format!("joint_{k}")), "{frame}");
                assert_eq!(f(b.into()), num(v, &format!("joint_{}", k + 1)), "{frame}");
            }
            Feedback::Gripper { stroke_um, effort_mnm, .. } => {
                assert_eq!(f(stroke_um.into()), num(v, "grippers_angle"));
                assert_eq!(f(effort_mnm.into()), num(v, "grippers_effort"));
            }
            Feedback::HighSpeed { motor, speed_mrad_s, current_ma, position_mrad } => {
                assert_eq!(f(speed_mrad_s.into()), num(v, "motor_speed"));
                assert_eq!(f(current_ma.into()), num(v, "current"));
                assert_eq!(f(position_mrad.into()), num(v, "pos"));
                assert!((driver_effort_mnm(motor, current_ma) - num(v, "effort")).abs() < 1e-9);
            }
            Feedback::LowSpeed { voltage_dv, driver_temp_c, motor_temp_c, status_bits, bus_current_ma, .. } => {
                assert_eq!(f(voltage_dv.into()), num(v, "vol"));
                assert_eq!(f(driver_temp_c.into()), num(v, "foc_temp"));
                assert_eq!(f(motor_temp_c.into()), num(v, "motor_temp"));
                assert_eq!(f(status_bits.into()), num(v, "foc_status_code"));
                assert_eq!(f(bus_current_ma.into()), num(v, "bus_current"));
                let enabled = v.get("enabled").and_then(Value::as_bool);
                assert_eq!(Some(status_bits & DRIVER_STATUS_ENABLED != 0), enabled);
            }
            Feedback::MotorLimits { motor, max_angle_ddeg, min_angle_ddeg, max_speed_raw } => {
                assert_eq!(f(motor.into()), num(v, "motor_num"));
                assert_eq!(f(max_angle_ddeg.into()), num(v, "max_angle_limit"));
                assert_eq!(f(min_angle_ddeg.into()), num(v, "min_angle_limit"));
                assert_eq!(f(max_speed_raw.into()), num(v, "max_joint_spd"));
            }
            Feedback::MotorMaxAccel { motor, max_accel_raw } => {
                assert_eq!(f(motor.into()), num(v, "joint_motor_num"));
                assert_eq!(f(max_accel_raw.into()), num(v, "max_joint_acc"));
            }
            Feedback::SetAck { instruction_index, zero_set_ok } => {
                assert_eq!(f(instruction_index.into()), num(v, "instruction_index"));
                assert_eq!(f(zero_set_ok.into()), num(v, "is_set_zero_successfully"));
            }
            Feedback::LeaderCommand(c) => match c {
                Command::MotionCtrl2 { control_mode, move_mode, speed_percent, mit_mode, residence_time_s, .. } => {
                    assert_eq!(f(control_mode.to_u8().into()), num(v, "ctrl_mode"));
                    assert_eq!(f(move_mode.to_u8().into()), num(v, "move_mode"));
                    assert_eq!(f(speed_percent.into()), num(v, "move_spd_rate_ctrl"));
                    assert_eq!(f(mit_mode.to_u8().into()), num(v, "mit_mode"));
                    assert_eq!(f(residence_time_s.into()), num(v, "residence_time"));
                }
                Command::Joint12 { j1_mdeg: a, j2_mdeg: b }
                | Command::Joint34 { j3_mdeg: a, j4_mdeg: b }
                | Command::Joint56 { j5_mdeg: a, j6_mdeg: b } => {
                    let k = usize::from(case.id - 0x155) * 2 + 1;
                    assert_eq!(f(a.into()), num(v, &format!("joint_{k}")));
                    assert_eq!(f(b.into()), num(v, &format!("joint_{}", k + 1)));
                }
                Command::Gripper { stroke_um, effort_mnm, code, set_zero } => {
                    assert_eq!(f(stroke_um.into()), num(v, "grippers_angle"));
                    assert_eq!(f(effort_mnm.into()), num(v, "grippers_effort"));
                    assert_eq!(f(code.to_u8().into()), num(v, "status_code"));
                    assert_eq!(if set_zero { 174.0 } else { 0.0 }, num(v, "set_zero"));
                }
                other => panic!("unexpected leader command {other:?}"),
            },
            Feedback::EndVelAccParams(p) => {
                assert_eq!(f(p.max_linear_vel_mm_s.into()), num(v, "end_max_linear_vel"));
                assert_eq!(f(p.max_angular_vel_mrad_s.into()), num(v, "end_max_angular_vel"));
                assert_eq!(f(p.max_linear_acc_mm_s2.into()), num(v, "end_max_linear_acc"));
                assert_eq!(f(p.max_angular_acc_mrad_s2.into()), num(v, "end_max_angular_acc"));
            }
            Feedback::CollisionLevels { levels } => {
                for (k, level) in levels.iter().enumerate() {
                    assert_eq!(f((*level).into()), num(v, &format!("joint_{}_protection_level", k + 1)));
                }
            }
            Feedback::GripperTeachParams(p) => {
                assert_eq!(f(p.teach_stroke_percent.into()), num(v, "teaching_range_per"));
                assert_eq!(f(p.max_stroke_mm.into()), num(v, "max_range_config"));
                assert_eq!(f(p.teach_friction.into()), num(v, "teaching_friction"));
            }
            Feedback::FirmwareChunk(_) => panic!("no firmware case expected here"),
        }
    }
    for id in [0x478, 0x47B, 0x47E] {
        assert!(g.decode.iter().any(|c| c.id == id && !c.sdk_dropped), "no golden reply 0x{id:03X}");
    }
    let bytes: Vec<u8> = g.firmware.chunks.iter().flat_map(|c| unhex(c)).collect();
    for c in &g.firmware.chunks {
        assert!(matches!(Feedback::decode(&CanFrame::new(0x4AF, unhex(c))), Ok(Feedback::FirmwareChunk(_))));
    }
    assert_eq!(firmware_version(&bytes).as_deref(), Some(g.firmware.version.as_str()));
}

fn pick<T: Copy + std::fmt::Debug + 'static>(all: &'static [T]) -> impl Strategy<Value = T> {
    proptest::sample::select(all)
}

fn command() -> impl Strategy<Value = Command> {
    let motion1 = (pick(EmergencyStop::ALL), 0u8..=8, 0u8..=7, any::<u8>(), any::<u16>(), any::<u16>()).prop_map(
        |(emergency_stop, trajectory, drag_teach, trajectory_index, name_index, crc16)| Command::MotionCtrl1 {
            emergency_stop,
            trajectory,
            drag_teach,
            trajectory_index,
            name_index,
            crc16,
        },
    );
    let motion2 = (
        pick(ControlMode::ALL),
        pick(MoveMode::ALL),
        0u8..=100,
        pick(MitMode::ALL),
        any::<u8>(),
        pick(InstallationPose::ALL),
    )
        .prop_map(|(control_mode, move_mode, speed_percent, mit_mode, residence_time_s, installation)| {
            Command::MotionCtrl2 { control_mode, move_mode, speed_percent, mit_mode, residence_time_s, installation }
        });
    let pairs = (0usize..6, any::<i32>(), any::<i32>()).prop_map(|(k, a, b)| match k {
        0 => Command::EndPoseXY { x_um: a, y_um: b },
        1 => Command::EndPoseZRx { z_um: a, rx_mdeg: b },
        2 => Command::EndPoseRyRz { ry_mdeg: a, rz_mdeg: b },
        3 => Command::Joint12 { j1_mdeg: a, j2_mdeg: b },
        4 => Command::Joint34 { j3_mdeg: a, j4_mdeg: b },
        _ => Command::Joint56 { j5_mdeg: a, j6_mdeg: b },
    });
    let gripper = (any::<i32>(), 0u16..=5000, pick(GripperCode::ALL), any::<bool>())
        .prop_map(|(stroke_um, effort_mnm, code, set_zero)| Command::Gripper { stroke_um, effort_mnm, code, set_zero });
    let mit = (1u8..=6, any::<u16>(), 0u16..=0xFFF, 0u16..=0xFFF, 0u16..=0xFFF, any::<u8>()).prop_map(
        |(joint, pos_raw, vel_raw, kp_raw, kd_raw, torque_raw)| {
            Command::Mit(MitCommand { joint, pos_raw, vel_raw, kp_raw, kd_raw, torque_raw })
        },
    );
    let config = prop_oneof![
        (pick(Linkage::ALL), pick(IdOffset::ALL), pick(IdOffset::ALL), pick(IdOffset::ALL)).prop_map(
            |(linkage, feedback_offset, control_offset, linkage_offset)| Command::MasterSlaveConfig {
                linkage,
                feedback_offset,
                control_offset,
                linkage_offset
            }
        ),
        (
            prop_oneof![
                (1u8..=6).prop_map(MotorSelect::Joint),
                Just(MotorSelect::Seven),
                Just(MotorSelect::AllIncludingGripper)
            ],
            any::<bool>()
        )
            .prop_map(|(motor, enable)| Command::MotorEnable { motor, enable }),
        (1u8..=6, pick(LimitQuery::ALL)).prop_map(|(motor, content)| Command::QueryMotorLimits { motor, content }),
        (1u8..=7, any::<bool>(), any::<bool>(), prop_oneof![0u16..=500, Just(0x7FFF)], any::<bool>()).prop_map(
            |(motor, set_zero, accel_valid, max_accel_centirad_s2, clear_error)| Command::JointConfig {
                motor,
                set_zero,
                accel_valid,
                max_accel_centirad_s2,
                clear_error
            }
        ),
        Just(Command::FirmwareQuery),
    ];
    let settings = prop_oneof![
        pick(MoveCPoint::ALL).prop_map(|point| Command::MoveCPoint { point }),
        pick(MasterHomeMode::ALL).prop_map(|mode| Command::MasterArmHome { mode }),
        (1u8..=6, any::<i16>(), any::<i16>(), prop_oneof![0u16..=3000, Just(0x7FFF)]).prop_map(
            |(motor, max_angle_ddeg, min_angle_ddeg, max_speed_raw)| Command::MotorLimitsSet {
                motor,
                max_angle_ddeg,
                min_angle_ddeg,
                max_speed_raw
            }
        ),
        (
            pick(ParamQuery::ALL),
            pick(ParamReset::ALL),
            pick(PeriodicFeedback48x::ALL),
            any::<bool>(),
            pick(EndLoad::ALL)
        )
            .prop_map(|(query, reset, feedback_48x, end_load_valid, end_load)| {
                Command::ParamQueryConfig { query, reset, feedback_48x, end_load_valid, end_load }
            }),
        end_vel_acc().prop_map(Command::EndVelAccSet),
        proptest::array::uniform6(0u8..=8).prop_map(|levels| Command::CollisionLevelsSet { levels }),
        (100u8..=200, proptest::sample::select(&[0u8, 70, 100][..]), 1u8..=10).prop_map(|(a, b, c)| {
            Command::GripperTeachParamsSet(GripperTeachParams {
                teach_stroke_percent: a,
                max_stroke_mm: b,
                teach_friction: c,
            })
        }),
    ];
    prop_oneof![motion1, motion2, pairs, gripper, mit, config, settings]
}

fn end_vel_acc() -> impl Strategy<Value = EndVelAcc> {
    (any::<u16>(), any::<u16>(), any::<u16>(), any::<u16>()).prop_map(|(a, b, c, d)| EndVelAcc {
        max_linear_vel_mm_s: a,
        max_angular_vel_mrad_s: b,
        max_linear_acc_mm_s2: c,
        max_angular_acc_mrad_s2: d,
    })
}

fn feedback() -> impl Strategy<Value = Feedback> {
    let status = (
        pick(FeedbackControlMode::ALL),
        pick(ArmStatusCode::ALL),
        pick(MoveMode::ALL),
        0u8..=7,
        any::<bool>(),
        any::<u8>(),
        any::<u16>(),
    )
        .prop_map(
            |(control_mode, status, move_mode, teach_state, motion_not_reached, trajectory_point, error_code)| {
                Feedback::ArmStatus {
                    control_mode,
                    status,
                    move_mode,
                    teach_state,
                    motion_not_reached,
                    trajectory_point,
                    error_code,
                }
            },
        );
    let pos = -1_000_000i32..=1_000_000;
    let ang = -361_000i32..=361_000;
    let joint = -3_000_000i32..=3_000_000;
    let poses = prop_oneof![
        (pos.clone(), pos.clone()).prop_map(|(x_um, y_um)| Feedback::EndPoseXY { x_um, y_um }),
        (pos, ang.clone()).prop_map(|(z_um, rx_mdeg)| Feedback::EndPoseZRx { z_um, rx_mdeg }),
        (ang.clone(), ang).prop_map(|(ry_mdeg, rz_mdeg)| Feedback::EndPoseRyRz { ry_mdeg, rz_mdeg }),
        (0usize..3, joint.clone(), joint).prop_map(|(k, a, b)| match k {
            0 => Feedback::Joint12 { j1_mdeg: a, j2_mdeg: b },
            1 => Feedback::Joint34 { j3_mdeg: a, j4_mdeg: b },
            _ => Feedback::Joint56 { j5_mdeg: a, j6_mdeg: b },
        }),
    ];
    let drivers = prop_oneof![
        (-150_000i32..=150_000, any::<i16>(), any::<u8>())
            .prop_map(|(stroke_um, effort_mnm, status_bits)| Feedback::Gripper { stroke_um, effort_mnm, status_bits }),
        (1u8..=6, any::<i16>(), any::<i16>(), any::<i32>()).prop_map(
            |(motor, speed_mrad_s, current_ma, position_mrad)| Feedback::HighSpeed {
                motor,
                speed_mrad_s,
                current_ma,
                position_mrad
            }
        ),
        (1u8..=6, any::<u16>(), any::<i16>(), any::<i8>(), any::<u8>(), any::<u16>()).prop_map(
            |(motor, voltage_dv, driver_temp_c, motor_temp_c, status_bits, bus_current_ma)| Feedback::LowSpeed {
                motor,
                voltage_dv,
                driver_temp_c,
                motor_temp_c,
                status_bits,
                bus_current_ma
            }
        ),
    ];
    let replies = prop_oneof![
        (1u8..=6, any::<i16>(), any::<i16>(), any::<u16>()).prop_map(
            |(motor, max_angle_ddeg, min_angle_ddeg, max_speed_raw)| Feedback::MotorLimits {
                motor,
                max_angle_ddeg,
                min_angle_ddeg,
                max_speed_raw
            }
        ),
        (1u8..=6, any::<u16>()).prop_map(|(motor, max_accel_raw)| Feedback::MotorMaxAccel { motor, max_accel_raw }),
        (any::<u8>(), any::<u8>())
            .prop_map(|(instruction_index, zero_set_ok)| Feedback::SetAck { instruction_index, zero_set_ok }),
        any::<[u8; 8]>().prop_map(Feedback::FirmwareChunk),
        end_vel_acc().prop_map(Feedback::EndVelAccParams),
        proptest::array::uniform6(0u8..=8).prop_map(|levels| Feedback::CollisionLevels { levels }),
        (any::<u8>(), any::<u8>(), any::<u8>()).prop_map(|(a, b, c)| Feedback::GripperTeachParams(
            GripperTeachParams { teach_stroke_percent: a, max_stroke_mm: b, teach_friction: c }
        )),
        command()
            .prop_filter("leader ids", |c| matches!(
                c,
                Command::MotionCtrl2 { .. }
                    | Command::Joint12 { .. }
                    | Command::Joint34 { .. }
                    | Command::Joint56 { .. }
                    | Command::Gripper { .. }
            ))
            .prop_map(Feedback::LeaderCommand),
    ];
    prop_oneof![status, poses, drivers, replies]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn commands_round_trip(cmd in command()) {
        let frame = cmd.encode().expect("valid command encodes");
        prop_assert_eq!(frame.dlc, 8);
        prop_assert_eq!(frame.id, cmd.id());
        prop_assert_eq!(Command::decode(&frame).expect("decodes"), cmd);
    }

    #[test]
    fn feedback_round_trips(fb in feedback()) {
        let frame = fb.encode().expect("valid feedback encodes");
        prop_assert_eq!(frame.dlc, 8);
        prop_assert_eq!(Feedback::decode(&frame).expect("decodes"), fb);
    }

    #[test]
    fn decoding_arbitrary_frames_never_panics(id in 0u32..0x800, payload in proptest::collection::vec(any::<u8>(), 0..=8)) {
        let frame = CanFrame::from_parts(id, &payload).expect("standard id, ≤ 8 bytes");
        let _ = Feedback::decode(&frame);
        let _ = Command::decode(&frame);
        if frame.dlc != 8 {
            prop_assert!(
                matches!(Feedback::decode(&frame), Err(ProtocolError::WrongDlc { .. })),
                "a short frame must be WrongDlc"
            );
        }
    }

    #[test]
    fn mit_quantisation_matches_the_sdk_formula(pos in -12.5f64..=12.5, vel in -45.0f64..=45.0, kp in 0.0f64..=500.0) {
        let m = MitCommand::from_si(3, pos, vel, kp, 0.0, 0.0).expect("in range");
        prop_assert_eq!(m.pos_raw, ((pos + 12.5) * 65535.0 / 25.0) as u16);
        prop_assert_eq!(m.vel_raw, ((vel + 45.0) * 4095.0 / 90.0) as u16);
        prop_assert!((m.pos_rad() - pos).abs() <= 25.0 / 65535.0 + 1e-12);
    }
}
