//! An archive in the authors' layout and a loopback HTTP server for it (tests of
//! `dlo dataset fetch` and `import`).

use std::io::{BufRead, BufReader, Write};
use std::net::TcpListener;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

/// One valid row of the paper's format (a synthetic sample, as numpy writes it).
pub fn row() -> &'static str {
    static ROW: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    ROW.get_or_init(|| {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("x.tsv");
        dlo::dataset::tsv::write_split(&p, &super::synthetic_samples(1, 3)).unwrap();
        std::fs::read_to_string(&p).unwrap()
    })
}

/// A split of `n` rows (the same valid row repeated).
pub fn split(n: usize) -> String {
    row().repeat(n)
}

/// An archive in the authors' layout: `prepared_datasets/<folder>/{train,val,test}.tsv`.
pub fn archive(sets: &[(&str, [usize; 3])], bad_row: Option<&str>) -> Vec<u8> {
    let mut z = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let opts = zip::write::SimpleFileOptions::default()
        .compression_method(zip::CompressionMethod::Deflated);
    for (folder, sizes) in sets {
        for (f, n) in ["train.tsv", "val.tsv", "test.tsv"].iter().zip(sizes) {
            z.start_file(format!("prepared_datasets/{folder}/{f}"), opts)
                .unwrap();
            let mut body = split(*n);
            if bad_row == Some(folder) && *f == "val.tsv" {
                // A row of 425 columns on line 3.
                let mut lines: Vec<String> = body.lines().map(str::to_string).collect();
                let cut = lines[2].rfind('\t').unwrap();
                lines[2].truncate(cut);
                body = lines.join("\n") + "\n";
            }
            z.write_all(body.as_bytes()).unwrap();
        }
    }
    z.finish().unwrap().into_inner()
}

/// The paper's sets: the two-wire ones small (identified by name), solar and braided at the
/// sizes that identify them.
pub fn paper_sets() -> Vec<(&'static str, [usize; 3])> {
    vec![
        ("06_09_final_off3cm_50cm", [30, 8, 6]),
        ("06_09_final_off3cm_45cm", [12, 4, 4]),
        ("06_09_final_off3cm_40cm", [10, 4, 4]),
        ("04_17_final_off3cm_55cm", [10, 3, 3]),
        ("06_09_final_off3cm_p2", [3378, 708, 1258]),
        ("06_09_final_off3cm_p3", [3674, 1042, 1420]),
    ]
}

#[derive(Clone, Copy)]
pub enum Mode {
    /// Serve the archive (ranges honoured).
    Serve,
    /// The first request gets half the body, then the connection drops; later ones are served.
    DropFirst,
    /// 404 for everything.
    NotFound,
}

/// A loopback HTTP server for `body` on an ephemeral port; returns its URL and the count of
/// requests that asked for a range.
pub fn serve(body: Vec<u8>, mode: Mode) -> (String, Arc<AtomicUsize>) {
    let l = TcpListener::bind("127.0.0.1:0").unwrap();
    let url = format!(
        "http://127.0.0.1:{}/download",
        l.local_addr().unwrap().port()
    );
    let ranges = Arc::new(AtomicUsize::new(0));
    let r = ranges.clone();
    std::thread::spawn(move || {
        for (n, stream) in l.incoming().enumerate() {
            let Ok(mut s) = stream else { continue };
            let mut reader = BufReader::new(s.try_clone().unwrap());
            let mut start = 0usize;
            loop {
                let mut line = String::new();
                if reader.read_line(&mut line).unwrap_or(0) == 0 || line == "\r\n" {
                    break;
                }
                let lower = line.to_ascii_lowercase();
                if let Some(v) = lower.strip_prefix("range: bytes=") {
                    start = v.trim().trim_end_matches('-').parse().unwrap_or(0);
                    r.fetch_add(1, Ordering::SeqCst);
                }
            }
            match mode {
                Mode::NotFound => {
                    let _ = s.write_all(
                        b"HTTP/1.1 404 Not Found\r\nContent-Length: 9\r\nConnection: close\r\n\r\nnot found",
                    );
                }
                _ => {
                    let rest = &body[start.min(body.len())..];
                    let head = if start > 0 {
                        format!(
                            "HTTP/1.1 206 Partial Content\r\nContent-Length: {}\r\nContent-Range: bytes {start}-{}/{}\r\nConnection: close\r\n\r\n",
                            rest.len(),
                            body.len() - 1,
                            body.len()
                        )
                    } else {
                        format!(
                            "HTTP/1.1 200 OK\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
                            rest.len()
                        )
                    };
                    let _ = s.write_all(head.as_bytes());
                    if matches!(mode, Mode::DropFirst) && n == 0 {
                        let _ = s.write_all(&rest[..rest.len() / 2]);
                        let _ = s.flush();
                        let _ = s.shutdown(std::net::Shutdown::Both);
                        continue;
                    }
                    let _ = s.write_all(rest);
                }
            }
        }
    });
    (url, ranges)
}

/// The names every set of [`paper_sets`] is installed under, sorted.
pub const ALL: [&str; 6] = [
    "recorded-braided-50",
    "recorded-solar-50",
    "recorded-two-wire-40",
    "recorded-two-wire-45",
    "recorded-two-wire-50",
    "recorded-two-wire-55",
];
