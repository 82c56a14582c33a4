//! Reading files a user names or a crash may have left behind: bounded in size, so a wrong path
//! or a damaged file cannot exhaust memory.

use std::io::Read;
use std::path::Path;

/// Why a bounded read failed.
#[derive(Debug, thiserror::Error)]
pub enum BoundedReadError {
    /// The file could not be opened or read.
    #[error(transparent)]
    Io(#[from] std::io::Error),
    /// The file holds more than the limit.
    #[error("{len} bytes is more than the {max}-byte limit")]
    TooLarge {
        /// Bytes the file holds (at least; a growing file stops being read at the limit).
        len: u64,
        /// The limit.
        max: u64,
    },
}

/// The bytes of `path`, refusing a file of more than `max` bytes. The length is checked before
/// reading, and the read stops one byte past `max` in case the file grows meanwhile.
pub fn read_bounded(path: &Path, max: u64) -> Result<Vec<u8>, BoundedReadError> {
    let file = std::fs::File::open(path)?;
    let len = file.metadata()?.len();
    if len > max {
        return Err(BoundedReadError::TooLarge { len, max });
    }
    let mut bytes = Vec::with_capacity(len as usize);
    file.take(max.saturating_add(1)).read_to_end(&mut bytes)?;
    if bytes.len() as u64 > max {
        return Err(BoundedReadError::TooLarge {
            len: bytes.len() as u64,
            max,
        });
    }
    Ok(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    #[test]
    fn reads_up_to_the_limit_and_refuses_more() {
        let mut file = tempfile::NamedTempFile::new().unwrap();
        file.write_all(&[7u8; 10]).unwrap();
        assert_eq!(read_bounded(file.path(), 10).unwrap(), vec![7u8; 10]);
        let e = read_bounded(file.path(), 9).unwrap_err();
        assert!(
            matches!(e, BoundedReadError::TooLarge { len: 10, max: 9 }),
            "{e}"
        );
        assert_eq!(e.to_string(), "10 bytes is more than the 9-byte limit");
        let gone = file.path().with_extension("gone");
        let missing = read_bounded(&gone, 10).unwrap_err();
        assert!(matches!(missing, BoundedReadError::Io(_)), "{missing}");
    }
}
