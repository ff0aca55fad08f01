//! Configuration files: the core's configuration types (re-exported) and [`load`], which reads,
//! parses and validates one file.

pub use stictiond_core::config::*;

use serde::de::DeserializeOwned;
use std::path::Path;

/// Largest configuration file accepted, bytes (a config of the most loops the daemon accepts is
/// far below it; anything larger is not a configuration).
pub const MAX_CONFIG_BYTES: u64 = 16 * 1024 * 1024;

pub use stictiond_core::text::{shown_path, MAX_PATH_CHARS};

/// Reads, parses and validates the file at `path`.
///
/// Only a regular file of at most [`MAX_CONFIG_BYTES`] is read. It is opened without blocking
/// (`O_NONBLOCK`) and checked on the open descriptor (`fstat`) before a byte is read, so a FIFO, a
/// device or a directory given as config is refused at once instead of hanging the caller (the
/// daemon's main thread on SIGHUP, `check-config`).
pub fn load<T: DeserializeOwned + Validate>(path: &Path) -> Result<T, ConfigError> {
    let origin = shown_path(path);
    let text = read_regular_file(path).map_err(|reason| ConfigError::Io {
        path: origin.clone(),
        reason,
    })?;
    parse(&text, &origin)
}

/// The text of the regular file at `path` (see [`load`]); `Err` says why not.
fn read_regular_file(path: &Path) -> Result<String, String> {
    use std::io::Read;
    use std::os::unix::fs::{FileTypeExt, OpenOptionsExt};
    let file = std::fs::OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NONBLOCK | libc::O_NOCTTY)
        .open(path)
        .map_err(|e| e.to_string())?;
    let meta = file.metadata().map_err(|e| e.to_string())?;
    let ft = meta.file_type();
    if !ft.is_file() {
        let kind = if ft.is_dir() {
            "a directory"
        } else if ft.is_fifo() {
            "a FIFO (named pipe)"
        } else if ft.is_socket() {
            "a socket"
        } else if ft.is_char_device() || ft.is_block_device() {
            "a device"
        } else {
            "not a regular file"
        };
        return Err(format!("{kind}, not a regular file"));
    }
    if meta.len() > MAX_CONFIG_BYTES {
        return Err(format!(
            "{} bytes, more than the {MAX_CONFIG_BYTES} a config may have",
            meta.len()
        ));
    }
    let mut text = String::new();
    // `take` bounds the read even if the file grows after the check.
    file.take(MAX_CONFIG_BYTES + 1)
        .read_to_string(&mut text)
        .map_err(|e| e.to_string())?;
    if text.len() as u64 > MAX_CONFIG_BYTES {
        return Err(format!(
            "more than the {MAX_CONFIG_BYTES} bytes a config may have"
        ));
    }
    Ok(text)
}
