//! The mock controller's reading of the TMscript statements the driver sends inside `$TMSCT`
//! (issue 4: `PTP("JPP",j1,..,j6,vel%,acc_ms,blend%,fine)`, `QueueTag(n[,wait])`,
//! `StopAndClearBuffer()`, `Pause()`, `Resume()`, `ScriptExit()`). Statements are separated by
//! `\r\n`, `\n` or `;`. This is the peer side; the driver's builders live in
//! `hal::tm::listen_node::script`.

use hal::Joints;

/// One parsed statement.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Statement {
    Ptp {
        joints_deg: Joints,
        speed_pct: f64,
        accel_ms: f64,
        blend_pct: f64,
        fine: bool,
    },
    QueueTag {
        tag: u32,
        wait: bool,
    },
    StopAndClearBuffer,
    Pause,
    Resume,
    ScriptExit,
}

/// Why a statement was rejected (reported as `ID,ERROR;line`).
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum StatementError {
    #[error("unknown function `{0}`")]
    UnknownFunction(String),
    #[error("syntax error")]
    Syntax,
    #[error("wrong argument count for {name}: {got}")]
    Arity { name: &'static str, got: usize },
    #[error("bad argument {0}")]
    BadArgument(usize),
}

fn split_call(stmt: &str) -> Result<(&str, Vec<&str>), StatementError> {
    let open = stmt.find('(').ok_or(StatementError::Syntax)?;
    if !stmt.ends_with(')') {
        return Err(StatementError::Syntax);
    }
    let name = stmt[..open].trim();
    let inner = stmt[open + 1..stmt.len() - 1].trim();
    let args = if inner.is_empty() {
        Vec::new()
    } else {
        inner.split(',').map(str::trim).collect()
    };
    Ok((name, args))
}

fn num(args: &[&str], i: usize) -> Result<f64, StatementError> {
    args[i]
        .parse::<f64>()
        .ok()
        .filter(|v| v.is_finite())
        .ok_or(StatementError::BadArgument(i))
}

fn boolean(s: &str, i: usize) -> Result<bool, StatementError> {
    match s {
        "true" | "1" => Ok(true),
        "false" | "0" => Ok(false),
        _ => Err(StatementError::BadArgument(i)),
    }
}

/// Parses one statement.
pub fn parse_statement(stmt: &str) -> Result<Statement, StatementError> {
    let (name, args) = split_call(stmt.trim())?;
    let arity = |n: &'static str, ok: bool| {
        if ok {
            Ok(())
        } else {
            Err(StatementError::Arity {
                name: n,
                got: args.len(),
            })
        }
    };
    match name {
        "PTP" => {
            arity("PTP", args.len() == 11)?;
            if args[0] != "\"JPP\"" {
                return Err(StatementError::BadArgument(0));
            }
            let mut joints_deg = [0.0; 6];
            for (k, j) in joints_deg.iter_mut().enumerate() {
                *j = num(&args, k + 1)?;
            }
            let speed_pct = num(&args, 7)?;
            if !(speed_pct > 0.0 && speed_pct <= 100.0) {
                return Err(StatementError::BadArgument(7));
            }
            let accel_ms = num(&args, 8)?;
            if accel_ms < 0.0 {
                return Err(StatementError::BadArgument(8));
            }
            let blend_pct = num(&args, 9)?;
            Ok(Statement::Ptp {
                joints_deg,
                speed_pct,
                accel_ms,
                blend_pct,
                fine: boolean(args[10], 10)?,
            })
        }
        "QueueTag" => {
            arity("QueueTag", (1..=2).contains(&args.len()))?;
            let tag: u32 = args[0]
                .parse()
                .map_err(|_| StatementError::BadArgument(0))?;
            if tag == 0 {
                return Err(StatementError::BadArgument(0));
            }
            let wait = match args.get(1) {
                Some(w) => boolean(w, 1)?,
                None => false,
            };
            Ok(Statement::QueueTag { tag, wait })
        }
        "StopAndClearBuffer" => {
            arity("StopAndClearBuffer", args.is_empty()).map(|_| Statement::StopAndClearBuffer)
        }
        "Pause" => arity("Pause", args.is_empty()).map(|_| Statement::Pause),
        "Resume" => arity("Resume", args.is_empty()).map(|_| Statement::Resume),
        "ScriptExit" => arity("ScriptExit", args.is_empty()).map(|_| Statement::ScriptExit),
        other => Err(StatementError::UnknownFunction(other.to_string())),
    }
}

/// Parses a whole script; on failure returns the 1-based numbers of the bad statements.
pub fn parse_script(script: &str) -> Result<Vec<Statement>, Vec<u16>> {
    let mut out = Vec::new();
    let mut bad = Vec::new();
    let stmts = script
        .split(['\n', ';'])
        .map(|s| s.trim_matches(['\r', ' ', '\t']))
        .filter(|s| !s.is_empty());
    for (i, s) in stmts.enumerate() {
        match parse_statement(s) {
            Ok(st) => out.push(st),
            Err(_) => bad.push(u16::try_from(i + 1).unwrap_or(u16::MAX)),
        }
    }
    if bad.is_empty() {
        Ok(out)
    } else {
        Err(bad)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn parses_the_driver_builders_output() {
        let mut s = hal::tm::listen_node::ScriptBuf::new();
        use hal::tm::listen_node::script;
        script::ptp_jpp(
            &mut s,
            &[0.0, -10.0, 90.0, 0.0, 90.0, 0.5],
            50,
            200,
            0,
            true,
        )
        .unwrap();
        script::newline(&mut s).unwrap();
        script::queue_tag(&mut s, 12, false).unwrap();
        let st = parse_script(&s).expect("valid");
        assert_eq!(
            st[0],
            Statement::Ptp {
                joints_deg: [0.0, -10.0, 90.0, 0.0, 90.0, 0.5],
                speed_pct: 50.0,
                accel_ms: 200.0,
                blend_pct: 0.0,
                fine: true
            }
        );
        assert_eq!(
            st[1],
            Statement::QueueTag {
                tag: 12,
                wait: false
            }
        );
    }

    #[test]
    fn bad_statements_are_numbered() {
        let r = parse_script("Pause()\r\nFly(1)\r\nResume()\r\nPTP(\"JPP\",1,2)");
        assert_eq!(r, Err(vec![2, 4]));
        assert_eq!(
            parse_script("StopAndClearBuffer()").unwrap(),
            vec![Statement::StopAndClearBuffer]
        );
    }

    proptest! {
        #[test]
        fn arbitrary_text_never_panics(s in "\\PC{0,80}") {
            let _ = parse_script(&s);
        }
    }
}
