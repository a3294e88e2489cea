//! Argument types shared by several commands: the library's method names, plus `none`.

use std::str::FromStr;

use posepipe_registration::icp::IcpMethod;
use posepipe_registration::pipeline::CoarseMethod;

/// `--method ransac|fgr|none`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MethodArg(pub Option<CoarseMethod>);

impl FromStr for MethodArg {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "none" => Ok(MethodArg(None)),
            s => s.parse().map(|m| MethodArg(Some(m))),
        }
    }
}

/// `--icp point-to-plane|point-to-point|none`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct IcpArg(pub Option<IcpMethod>);

impl FromStr for IcpArg {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "none" => Ok(IcpArg(None)),
            s => s.parse().map(|m| IcpArg(Some(m))),
        }
    }
}
