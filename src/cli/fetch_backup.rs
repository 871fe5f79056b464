//! `mocapdb fetch-backup`: a running service's `GET /v1/backup` written to a folder of
//! backups, checked before it is named one, and the newest kept.
//!
//! What a nightly job runs (the Compose backup service, the Kubernetes CronJob), so a backup
//! nobody checked is never kept as one: the archive streams into `mocapdb-<UTC>.tar.part`, is
//! synced, then verified as `mocapdb verify-backup` does (the manifest, every entry's SHA-256);
//! only then is it renamed `mocapdb-<UTC>.tar` (and the folder synced), and the oldest beyond
//! `--keep` removed. A transfer cut short, an error answer or a damaged archive leaves a
//! `.part` (removed by the next run) and exits non-zero, naming what went wrong; the kept
//! backups are untouched.

use anyhow::{bail, Context, Result};
use http_body_util::{BodyExt, Empty};
use hyper::body::Bytes;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

#[derive(clap::Args, Debug)]
pub struct FetchBackupArgs {
    /// The service, `http://HOST:PORT` (HTTP on a trusted network, as the service speaks it).
    #[arg(long)]
    pub url: String,
    /// The folder of backups (created when absent).
    #[arg(long)]
    pub dir: PathBuf,
    /// Backups kept, newest first (at least 1).
    #[arg(long, default_value_t = 14)]
    pub keep: usize,
    /// Environment variable holding the bearer token (the first of a comma-separated list, as
    /// the service's `auth.tokens`); unset or empty: no token is sent.
    #[arg(long, default_value = "MOCAPDB__AUTH__TOKENS")]
    pub token_env: String,
    /// The whole transfer must end within this many seconds.
    #[arg(long, default_value_t = 7200)]
    pub timeout_secs: u64,
}

/// Backups this command writes and keeps: `mocapdb-<UTC time>.tar` (the stamps sort as times).
const PREFIX: &str = "mocapdb-";

/// `mocapdb fetch-backup --url URL --dir DIR [--keep N]`.
pub fn fetch_backup(args: FetchBackupArgs) -> Result<()> {
    anyhow::ensure!(args.keep >= 1, "--keep must be at least 1");
    let (host, port) = host_port(&args.url)?;
    std::fs::create_dir_all(&args.dir)
        .with_context(|| format!("creating {}", args.dir.display()))?;
    // Held to the end: a second run into the folder stops here instead of removing this
    // one's `.part` below.
    let _one = lock_dir(&args.dir)?;
    for stale in entries(&args.dir, ".tar.part")? {
        std::fs::remove_file(&stale).with_context(|| format!("removing {}", stale.display()))?;
    }
    let token = std::env::var(&args.token_env)
        .ok()
        .and_then(|t| t.split(',').next().map(|t| t.trim().to_string()))
        .filter(|t| !t.is_empty());
    let stamp = utc_stamp(SystemTime::now());
    let part = args.dir.join(format!("{PREFIX}{stamp}.tar.part"));
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let fetch = download(&host, port, token.as_deref(), &part);
    let bytes = rt
        .block_on(async {
            tokio::time::timeout(Duration::from_secs(args.timeout_secs.max(1)), fetch).await
        })
        .map_err(|_| anyhow::anyhow!("the transfer took over {} s", args.timeout_secs))?
        .with_context(|| format!("GET {}/v1/backup into {}", args.url, part.display()))?;
    let checked = mocapdb::store::backup::verify(&part).with_context(|| {
        format!(
            "{} is not a whole backup (left as .part; the next run removes it)",
            part.display()
        )
    })?;
    let kept = args.dir.join(format!("{PREFIX}{stamp}.tar"));
    std::fs::rename(&part, &kept).with_context(|| format!("naming {}", kept.display()))?;
    std::fs::File::open(&args.dir)?.sync_all()?;
    // The one just kept is the newest whatever the names say (a clock set back).
    let mut all: Vec<PathBuf> = entries(&args.dir, ".tar")?
        .into_iter()
        .filter(|p| *p != kept)
        .collect();
    all.sort();
    all.push(kept.clone());
    let removed = all.len().saturating_sub(args.keep);
    for old in &all[..removed] {
        std::fs::remove_file(old).with_context(|| format!("removing {}", old.display()))?;
    }
    writeln!(
        std::io::stdout().lock(),
        "{}: {:.1} MB, {} stores, every SHA-256 as the manifest lists; {} kept, {removed} removed",
        kept.display(),
        bytes as f64 / 1e6,
        checked.manifest.stores.len(),
        all.len() - removed
    )?;
    Ok(())
}

/// An exclusive lock on `dir/.fetch-backup.lock` (`flock`: released when the process ends,
/// however it ends, so a crash leaves none behind); another run holding it is an error.
fn lock_dir(dir: &Path) -> Result<std::fs::File> {
    use std::os::fd::AsRawFd;
    let path = dir.join(".fetch-backup.lock");
    let file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .with_context(|| format!("opening {}", path.display()))?;
    // SAFETY: flock on a descriptor this function owns; no memory is involved.
    if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
        bail!(
            "another fetch-backup is writing into {} (it holds {})",
            dir.display(),
            path.display()
        );
    }
    Ok(file)
}

/// `http://HOST[:PORT][/]` as host and port (80 when none).
fn host_port(url: &str) -> Result<(String, u16)> {
    let Some(rest) = url.strip_prefix("http://") else {
        bail!("--url {url:?}: expected http://HOST:PORT (the service speaks plain HTTP)");
    };
    let rest = rest.trim_end_matches('/');
    anyhow::ensure!(
        !rest.is_empty() && !rest.contains('/'),
        "--url {url:?}: expected http://HOST:PORT, without a path"
    );
    if let Some(v6) = rest.strip_prefix('[') {
        let (h, p) = v6
            .split_once(']')
            .with_context(|| format!("--url {url:?}: an IPv6 address ends with ]"))?;
        let port = match p.strip_prefix(':') {
            Some(p) => p
                .parse()
                .with_context(|| format!("--url {url:?}: port {p:?} is not a number"))?,
            None => 80,
        };
        return Ok((h.to_string(), port));
    }
    Ok(match rest.rsplit_once(':') {
        Some((h, p)) => (
            h.to_string(),
            p.parse()
                .with_context(|| format!("--url {url:?}: port {p:?} is not a number"))?,
        ),
        None => (rest.to_string(), 80),
    })
}

/// The archive of `GET /v1/backup` streamed into `part` and synced; its length.
async fn download(host: &str, port: u16, token: Option<&str>, part: &Path) -> Result<u64> {
    let stream = tokio::net::TcpStream::connect((host, port))
        .await
        .with_context(|| format!("connecting to {host}:{port}"))?;
    let (mut send, conn) =
        hyper::client::conn::http1::handshake(hyper_util::rt::TokioIo::new(stream)).await?;
    tokio::spawn(conn);
    let mut req = hyper::Request::get("/v1/backup").header(hyper::header::HOST, host);
    if let Some(t) = token {
        req = req.header(hyper::header::AUTHORIZATION, format!("Bearer {t}"));
    }
    let mut resp = send.send_request(req.body(Empty::<Bytes>::new())?).await?;
    let status = resp.status();
    if !status.is_success() {
        let body = resp.into_body().collect().await?.to_bytes();
        let text = String::from_utf8_lossy(&body[..body.len().min(1024)]).into_owned();
        bail!("the service answered {status}: {text}");
    }
    let mut file = std::io::BufWriter::with_capacity(1 << 20, std::fs::File::create(part)?);
    let mut bytes = 0u64;
    while let Some(frame) = resp.body_mut().frame().await {
        if let Ok(data) = frame?.into_data() {
            file.write_all(&data)?;
            bytes += data.len() as u64;
        }
    }
    file.into_inner().map_err(|e| e.into_error())?.sync_all()?;
    Ok(bytes)
}

/// The files of `dir` named `mocapdb-*` + `suffix` (exactly: `.tar` is not `.tar.part`).
fn entries(dir: &Path, suffix: &str) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).with_context(|| format!("reading {}", dir.display()))? {
        let name = e?.file_name();
        let Some(name) = name.to_str() else { continue };
        let stamp = name
            .strip_suffix(suffix)
            .and_then(|s| s.strip_prefix(PREFIX))
            .unwrap_or("");
        if is_stamp(stamp) {
            out.push(dir.join(name));
        }
    }
    Ok(out)
}

/// Whether `s` is a [`utc_stamp`]: `YYYYMMDDTHHMMSSZ` (a hand-named `mocapdb-manual.tar` is
/// neither rotated nor counted).
fn is_stamp(s: &str) -> bool {
    let b = s.as_bytes();
    b.len() == 16
        && b[8] == b'T'
        && b[15] == b'Z'
        && b.iter()
            .enumerate()
            .all(|(i, c)| i == 8 || i == 15 || c.is_ascii_digit())
}

/// `t` as `YYYYMMDDTHHMMSSZ` (UTC).
fn utc_stamp(t: SystemTime) -> String {
    let secs = t.duration_since(UNIX_EPOCH).map_or(0, |d| d.as_secs());
    let (days, rem) = ((secs / 86_400) as i64, secs % 86_400);
    // Civil date from days since 1970-01-01 (Howard Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}{month:02}{day:02}T{:02}{:02}{:02}Z",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stamps_are_utc_times_that_sort_as_times() {
        let at = |s: u64| utc_stamp(UNIX_EPOCH + Duration::from_secs(s));
        assert_eq!(at(0), "19700101T000000Z");
        assert_eq!(at(951_782_400), "20000229T000000Z");
        assert_eq!(at(1_798_200_000), "20261225T120000Z");
        assert!(at(1_798_200_000) < at(1_798_200_001));
        assert!(is_stamp(&at(1_798_200_000)) && !is_stamp("manual") && !is_stamp("2026"));
    }

    #[test]
    fn urls_are_host_and_port_or_refused_naming_what_is_wrong() {
        assert_eq!(
            host_port("http://mocapdb:8080").unwrap(),
            ("mocapdb".into(), 8080)
        );
        assert_eq!(
            host_port("http://10.0.0.2/").unwrap(),
            ("10.0.0.2".into(), 80)
        );
        assert!(host_port("https://x:1")
            .unwrap_err()
            .to_string()
            .contains("plain HTTP"));
        assert!(host_port("http://x:1/v1")
            .unwrap_err()
            .to_string()
            .contains("without a path"));
        assert!(host_port("http://x:port")
            .unwrap_err()
            .to_string()
            .contains("not a number"));
    }

    #[test]
    fn a_second_run_into_the_same_folder_is_refused_while_the_first_holds_it() {
        let tmp = tempfile::tempdir().unwrap();
        let first = lock_dir(tmp.path()).unwrap();
        let e = lock_dir(tmp.path()).unwrap_err().to_string();
        assert!(e.contains("another fetch-backup"), "{e}");
        drop(first);
        lock_dir(tmp.path()).unwrap();
    }

    #[test]
    fn only_this_command_s_files_are_listed() {
        let tmp = tempfile::tempdir().unwrap();
        for n in [
            "mocapdb-20261225T120000Z.tar",
            "mocapdb-20261225T120001Z.tar.part",
            "other.tar",
            "mocapdb-.tar",
            "mocapdb-manual.tar",
            "mocapdb-20261225T120002Z.tar.tar",
        ] {
            std::fs::write(tmp.path().join(n), b"").unwrap();
        }
        let names = |s| {
            let mut v: Vec<String> = entries(tmp.path(), s)
                .unwrap()
                .iter()
                .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
                .collect();
            v.sort();
            v
        };
        assert_eq!(names(".tar"), ["mocapdb-20261225T120000Z.tar"]);
        assert_eq!(names(".tar.part"), ["mocapdb-20261225T120001Z.tar.part"]);
    }
}
