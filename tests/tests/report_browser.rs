//! `rhp-eval report` in a real browser: a tiny store made through the binaries, two runs
//! (RHP and variant A) trained and evaluated, their report written, then rendered by headless
//! Chromium. The screenshot must not be blank (more than one colour), every `<img>` must have
//! loaded (the page's own script marks the count on `<body>`, read back from `--dump-dom`), and
//! the page must fetch nothing from elsewhere. As a second check, independent of the browser,
//! every embedded image is decoded here: each PNG is byte for byte one of the evaluation's
//! plot files, with a PNG header of a non-empty size, and the training curves are an SVG.
//!
//! Chromium comes from `pipelines/setup.sh` (Debian's `chromium`). Where it is missing the test
//! says so and passes, unless `RHP_BROWSER=require` (set by `.ci/run`), which makes a missing
//! browser a failure.
mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// The browser's program: the first of the usual names found on `PATH`.
fn chromium() -> Option<PathBuf> {
    let path = std::env::var_os("PATH")?;
    ["chromium", "chromium-browser", "google-chrome"]
        .iter()
        .flat_map(|name| std::env::split_paths(&path).map(move |dir| dir.join(name)))
        .find(|p| p.is_file())
}

/// Runs `command` to its end or `limit`, whichever comes first (then kills it): its stdout.
fn run_with_limit(mut command: Command, limit: Duration) -> (bool, String, String) {
    let dir = tempfile::tempdir().unwrap();
    let (out, err) = (dir.path().join("out"), dir.path().join("err"));
    let mut child = command
        .stdin(Stdio::null())
        .stdout(std::fs::File::create(&out).unwrap())
        .stderr(std::fs::File::create(&err).unwrap())
        .spawn()
        .unwrap();
    let start = Instant::now();
    let success = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status.success();
        }
        if start.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            break false;
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    (
        success,
        std::fs::read_to_string(&out).unwrap_or_default(),
        std::fs::read_to_string(&err).unwrap_or_default(),
    )
}

/// Headless Chromium on `page` with `flags` (its own profile folder, no sandbox: CI runs as
/// root).
fn headless(browser: &Path, profile: &Path, page: &Path, flags: &[String]) -> String {
    let mut command = Command::new(browser);
    command
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-dev-shm-usage",
            "--no-first-run",
            "--hide-scrollbars",
        ])
        .arg(format!("--user-data-dir={}", profile.display()))
        .args(flags)
        .arg(format!("file://{}", page.display()));
    let (ok, out, err) = run_with_limit(command, Duration::from_secs(120));
    assert!(ok, "chromium {flags:?} failed:\n{err}");
    out
}

/// Standard base64 decoded (written here, independently of the report's encoder).
fn unbase64(text: &str) -> Vec<u8> {
    let value = |c: u8| match c {
        b'A'..=b'Z' => c - b'A',
        b'a'..=b'z' => c - b'a' + 26,
        b'0'..=b'9' => c - b'0' + 52,
        b'+' => 62,
        b'/' => 63,
        _ => panic!("not base64: {}", c as char),
    };
    let digits: Vec<u8> = text.bytes().filter(|c| *c != b'=').map(value).collect();
    let mut out = Vec::new();
    for chunk in digits.chunks(4) {
        let n = chunk
            .iter()
            .enumerate()
            .fold(0u32, |n, (k, d)| n | (u32::from(*d) << (18 - 6 * k)));
        for k in 0..chunk.len() - 1 {
            out.push((n >> (16 - 8 * k)) as u8);
        }
    }
    out
}

/// The values of attribute `name` (`src`, `href`) in `html`.
fn attributes<'a>(html: &'a str, name: &str) -> Vec<&'a str> {
    let key = format!(" {name}=\"");
    html.match_indices(&key)
        .map(|(at, _)| {
            let rest = &html[at + key.len()..];
            &rest[..rest.find('"').unwrap()]
        })
        .collect()
}

/// A decoded PNG: (width, height, RGBA pixels).
fn decode_png(bytes: &[u8]) -> (u32, u32, Vec<[u8; 4]>) {
    let mut decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    decoder.set_transformations(png::Transformations::EXPAND | png::Transformations::ALPHA);
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    let bytes = &buf[..info.buffer_size()];
    let channels = info.color_type.samples();
    let pixels = bytes
        .chunks(channels)
        .map(|p| match channels {
            4 => [p[0], p[1], p[2], p[3]],
            2 => [p[0], p[0], p[0], p[1]],
            _ => panic!("unexpected PNG colour type {:?}", info.color_type),
        })
        .collect();
    (info.width, info.height, pixels)
}

#[test]
fn the_report_renders_in_a_headless_browser_with_every_image() {
    let required = std::env::var("RHP_BROWSER").is_ok_and(|v| v == "require");
    let Some(browser) = chromium() else {
        assert!(
            !required,
            "RHP_BROWSER=require but no chromium on PATH (pipelines/setup.sh installs Debian's chromium)"
        );
        eprintln!(
            "skipped: no chromium on PATH (pipelines/setup.sh installs it; RHP_BROWSER=require makes this a failure)"
        );
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let (raw, store) = (dir.path().join("raw"), dir.path().join("store"));
    common::tiny_store_by_binaries(&raw, &store);
    common::train_and_evaluate_by_binaries(&store, "r-rhp", &[]);
    common::train_and_evaluate_by_binaries(&store, "r-a", &["--variant", "a"]);
    let s = store.to_string_lossy().into_owned();
    let (code, out, err) = common::run_binary(
        "rhp-eval",
        &[
            "report",
            "--store",
            &s,
            "--runs",
            "r-rhp,r-a",
            "--name",
            "t",
        ],
    );
    assert_eq!(code, Some(0), "{err}");
    let page = store.join("reports/t.html");
    assert_eq!(
        out.trim_end().split(" (").next().unwrap_or_default(),
        format!("report: {}", page.display()),
        "{out}"
    );
    let html = std::fs::read_to_string(&page).unwrap();

    // Nothing from elsewhere: every image is a data URI, every link an anchor of the page.
    let sources = attributes(&html, "src");
    assert!(!sources.is_empty(), "no images in the page");
    for src in &sources {
        assert!(
            src.starts_with("data:image/"),
            "an image from elsewhere: {src:.80}"
        );
    }
    for href in attributes(&html, "href") {
        assert!(href.starts_with('#'), "a link from the page: {href}");
    }
    assert!(!html.contains("<link") && !html.contains("@import") && !html.contains("url("));
    // What the page holds: both conventions of Table I, Tables III/IV, the configurations
    // and the keys in which they differ (the variant, here).
    for text in [
        "Table I (the paper&#39;s convention)",
        "Table I (per-horizon minimum)",
        "Tables III/IV",
        "Keys in which the runs differ",
        "<code>model.variant</code>",
        "r-rhp <code>config.json</code>",
        "r-a <code>config.json</code>",
    ] {
        assert!(html.contains(text), "the page lacks `{text}`");
    }

    // Every embedded image decoded here: the PNGs are the evaluation's plot files, the
    // training curves an SVG.
    let plot_files: Vec<Vec<u8>> = ["r-rhp", "r-a"]
        .iter()
        .flat_map(|run| {
            std::fs::read_dir(store.join("eval").join(run).join("test/plots"))
                .unwrap()
                .map(|e| e.unwrap().path())
                .filter(|p| p.extension().is_some_and(|e| e == "png"))
                .collect::<Vec<_>>()
        })
        .map(|p| std::fs::read(p).unwrap())
        .collect();
    let (mut pngs, mut svgs) = (0, 0);
    for src in &sources {
        let (mime, data) = src
            .strip_prefix("data:")
            .and_then(|s| s.split_once(";base64,"))
            .unwrap();
        let bytes = unbase64(data);
        match mime {
            "image/png" => {
                let (w, h, _) = decode_png(&bytes);
                assert!(w > 100 && h > 100, "a PNG of {w}x{h}");
                assert!(
                    plot_files.contains(&bytes),
                    "an embedded PNG that is none of the plot files"
                );
                pngs += 1;
            }
            "image/svg+xml" => {
                let text = String::from_utf8(bytes).unwrap();
                assert!(
                    text.contains("<svg") && text.contains("width=\""),
                    "{text:.200}"
                );
                assert!(
                    text.contains("r-rhp") && text.contains("r-a"),
                    "the curves' legend"
                );
                svgs += 1;
            }
            other => panic!("an image of type {other}"),
        }
    }
    assert_eq!(pngs, plot_files.len(), "every plot is on the page once");
    assert_eq!(svgs, 1, "one figure of training curves");

    // The browser: every image loaded (the page's script counts them on <body>).
    let profile = dir.path().join("chromium-profile");
    let dom = headless(
        &browser,
        &profile,
        &page,
        &["--virtual-time-budget=10000".into(), "--dump-dom".into()],
    );
    let body = dom
        .find("<body")
        .map(|at| &dom[at..at + dom[at..].find('>').unwrap()])
        .unwrap_or_else(|| panic!("no <body> in the DOM:\n{dom:.2000}"));
    let count = |name: &str| -> usize {
        let key = format!("{name}=\"");
        let at = body
            .find(&key)
            .unwrap_or_else(|| panic!("the page's script did not run: {body}"))
            + key.len();
        body[at..at + body[at..].find('"').unwrap()]
            .parse()
            .unwrap()
    };
    assert_eq!(count("data-images"), sources.len(), "{body}");
    assert_eq!(
        count("data-images-loaded"),
        sources.len(),
        "not every image loaded: {body}"
    );

    // The screenshot is not blank: more than one colour, and a fair share of non-white.
    let shot = dir.path().join("report.png");
    headless(
        &browser,
        &profile,
        &page,
        &[
            format!("--screenshot={}", shot.display()),
            "--window-size=1200,2400".into(),
            "--virtual-time-budget=10000".into(),
        ],
    );
    let (w, h, pixels) = decode_png(&std::fs::read(&shot).unwrap());
    assert_eq!((w, h), (1200, 2400));
    let first = pixels[0];
    assert!(
        pixels.iter().any(|p| *p != first),
        "the screenshot is one colour"
    );
    let ink = pixels
        .iter()
        .filter(|p| p[0] < 200 || p[1] < 200 || p[2] < 200)
        .count();
    assert!(
        ink * 200 > pixels.len(),
        "the screenshot is almost blank: {ink} of {} pixels not white",
        pixels.len()
    );
}
