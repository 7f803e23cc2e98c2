//! How the command-line tools print and end.
//!
//! Both tools print their results with [`outln!`](crate::outln), which returns a
//! [`StdoutError`] instead of panicking when stdout is gone, and end `main` with
//! [`exit_code`]:
//!
//! * success: the command's own exit code;
//! * stdout closed by the reader (`tfgrasp detect *.tiff | head -1`): exit
//!   [`EXIT_STDOUT_CLOSED`] (141, what a shell reports for a program killed by SIGPIPE)
//!   with nothing on stderr;
//! * any other failure: one line `error: outer: cause: ...` on stderr ([`one_line`]) and
//!   exit [`EXIT_ERROR`] (2).

use std::fmt;
use std::io::{self, Write};
use std::process::ExitCode;

/// Exit code of a failed command.
pub const EXIT_ERROR: u8 = 2;
/// Exit code when the reader closed stdout: 128 + SIGPIPE, as a shell reports a program the
/// signal ended.
pub const EXIT_STDOUT_CLOSED: u8 = 141;

/// Writing the results to stdout failed.
#[derive(Debug)]
pub struct StdoutError(pub io::Error);

impl StdoutError {
    /// Whether the reader closed the pipe (a normal way to stop reading, not a failure).
    pub fn is_closed(&self) -> bool {
        self.0.kind() == io::ErrorKind::BrokenPipe
    }
}

impl fmt::Display for StdoutError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "cannot write to stdout: {}", self.0)
    }
}

impl std::error::Error for StdoutError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        Some(&self.0)
    }
}

/// `println!` that returns `Result<(), StdoutError>` instead of panicking when stdout
/// cannot be written (closed pipe, full disk).
#[macro_export]
macro_rules! outln {
    ($($arg:tt)*) => {{
        use ::std::io::Write as _;
        ::std::writeln!(::std::io::stdout().lock(), $($arg)*)
            .map_err($crate::cli::StdoutError)
    }};
}

/// The error and its causes on one line, `outer: cause: ...`, leaving out a cause whose
/// text the line already holds (several error types print their source in their own
/// message), with line breaks turned into spaces.
pub fn one_line(e: &anyhow::Error) -> String {
    let mut line = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if line.contains(&text) {
            continue;
        }
        if !line.is_empty() {
            line.push_str(": ");
        }
        line.push_str(&text);
    }
    line.replace(['\n', '\r'], " ")
}

/// Whether `e` is stdout closed by its reader.
fn is_closed_stdout(e: &anyhow::Error) -> bool {
    e.chain().any(|c| {
        c.downcast_ref::<StdoutError>()
            .is_some_and(StdoutError::is_closed)
    })
}

/// The process's exit code for a command's result (see the module docs), printing the
/// error line for a failure. Flushes stdout first, so a failure to write the last
/// buffered output is reported too.
pub fn exit_code(result: anyhow::Result<ExitCode>) -> ExitCode {
    let result = result.and_then(|code| {
        io::stdout().flush().map_err(StdoutError)?;
        Ok(code)
    });
    match result {
        Ok(code) => code,
        Err(e) if is_closed_stdout(&e) => ExitCode::from(EXIT_STDOUT_CLOSED),
        Err(e) => {
            // Nothing better to do if stderr is gone as well.
            let _ = writeln!(io::stderr(), "error: {}", one_line(&e));
            ExitCode::from(EXIT_ERROR)
        }
    }
}

/// Runs `command` with stdout piped and closes the pipe's read end after `lines` lines
/// (0: before the program writes anything), as `| head -n LINES` does; returns the exit
/// code and what the program wrote on stderr. For the tools' end-to-end tests.
pub fn run_closing_stdout(
    command: &mut std::process::Command,
    lines: usize,
) -> io::Result<(Option<i32>, String)> {
    use std::io::{BufRead, BufReader};
    use std::process::Stdio;
    let mut child = command
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()?;
    if let Some(stdout) = child.stdout.take() {
        let mut reader = BufReader::new(stdout);
        let mut line = String::new();
        for _ in 0..lines {
            line.clear();
            reader.read_line(&mut line)?;
        }
    }
    let out = child.wait_with_output()?;
    Ok((
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use anyhow::Context;

    #[test]
    fn one_line_joins_causes_and_skips_repeats() {
        let inner = anyhow::anyhow!("file ends early");
        let e = inner
            .context("invalid model: file ends early")
            .context("frame a.tiff");
        assert_eq!(one_line(&e), "frame a.tiff: invalid model: file ends early");
        let e = anyhow::anyhow!("two\nlines").context("outer");
        assert_eq!(one_line(&e), "outer: two lines");
    }

    #[test]
    fn only_a_closed_stdout_is_quiet() {
        let closed = || StdoutError(io::Error::from(io::ErrorKind::BrokenPipe));
        let e = anyhow::Error::new(closed()).context("printing frame 3");
        assert!(is_closed_stdout(&e));
        let full = StdoutError(io::Error::from(io::ErrorKind::StorageFull));
        assert!(!is_closed_stdout(&anyhow::Error::new(full)));
        // A broken pipe elsewhere (a socket, a FIFO given as an output file) is an error.
        let other: anyhow::Result<()> =
            Err(io::Error::from(io::ErrorKind::BrokenPipe)).context("writing out.png");
        assert!(!is_closed_stdout(&other.unwrap_err()));
    }

    #[test]
    fn exit_codes() {
        let closed = StdoutError(io::Error::from(io::ErrorKind::BrokenPipe));
        assert_eq!(
            exit_code(Err(closed.into())),
            ExitCode::from(EXIT_STDOUT_CLOSED)
        );
        assert_eq!(
            exit_code(Err(anyhow::anyhow!("bad"))),
            ExitCode::from(EXIT_ERROR)
        );
        assert_eq!(exit_code(Ok(ExitCode::from(1))), ExitCode::from(1));
    }
}
