//! Issue 4 through the real `vservo extract` binary: inputs (folder, Y4M, MP4 via ffmpeg),
//! figures, and bad input (one-line error naming the file/frame, non-zero exit, no output).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use vservo_reference::Reference;
use vservo_testkit::{bank, bank_truth as truth, temp_dir as tmp};

fn vservo(args: &[&std::ffi::OsStr]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_vservo"))
        .arg("extract")
        .args(args)
        .output()
        .expect("run vservo")
}

fn extract(input: &Path, out: &Path, extra: &[&str]) -> Output {
    let mut a: Vec<&std::ffi::OsStr> = vec![input.as_os_str(), "-o".as_ref(), out.as_os_str()];
    a.extend(extra.iter().map(|s| std::ffi::OsStr::new(*s)));
    vservo(&a)
}

/// (max |e_xy| px, max |e_scale| %, max |e_theta| deg).
fn max_errors(r: &Reference, truth: &[[f64; 4]]) -> (f64, f64, f64) {
    assert_eq!(r.len(), truth.len());
    r.samples()
        .iter()
        .zip(truth)
        .fold((0.0f64, 0.0f64, 0.0f64), |m, (s, t)| {
            let x = &s.xi.0;
            (
                m.0.max((x[0] - t[0]).hypot(x[1] - t[1])),
                m.1.max(((x[2] / t[2] - 1.0) * 100.0).abs()),
                m.2.max((x[3] - t[3]).to_degrees().abs()),
            )
        })
}

fn require_ffmpeg() {
    let ok = Command::new("ffmpeg")
        .arg("-version")
        .output()
        .is_ok_and(|o| o.status.success());
    assert!(
        ok,
        "ffmpeg is not installed: this test needs it (apt-get install -y ffmpeg)"
    );
}

/// Encodes `dir`'s `frame_%04d.png` at 8 frames/s into `out` with ffmpeg's `options`.
fn encode_at_8_fps(dir: &Path, options: &[&str], out: &Path) {
    let o = Command::new("ffmpeg")
        .args(["-v", "error", "-y", "-framerate", "8", "-i"])
        .arg(dir.join("frame_%04d.png"))
        .args(options)
        .arg(out)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "ffmpeg: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

/// A Y4M (C420jpeg or Cmono) of the first `n` frames of `dir`.
fn write_y4m(dir: &Path, n: usize, mono: bool, out: &Path) {
    let mut bytes = Vec::new();
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "png"))
        .collect();
    files.sort();
    for (i, f) in files.iter().take(n).enumerate() {
        let img = image::open(f).unwrap().into_luma8();
        let (w, h) = img.dimensions();
        if i == 0 {
            let c = if mono { "mono" } else { "420jpeg" };
            bytes.extend_from_slice(format!("YUV4MPEG2 W{w} H{h} F8:1 Ip A1:1 C{c}\n").as_bytes());
        }
        bytes.extend_from_slice(b"FRAME\n");
        bytes.extend_from_slice(img.as_raw());
        if !mono {
            bytes.extend(std::iter::repeat_n(
                128u8,
                2 * (w as usize / 2) * (h as usize / 2),
            ));
        }
    }
    std::fs::write(out, bytes).unwrap();
}

/// Names of files in `dir` (to check that no temporary or partial output is left).
fn listing(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

#[test]
fn extract_folder_and_y4m_agree_and_write_the_reference_and_figures() {
    let spiral = bank().join("videos/spiral");
    let d = tmp("folder");
    let out = d.join("ref.csv");
    let o = extract(
        &spiral,
        &out,
        &[
            "--plot",
            d.join("plots").to_str().unwrap(),
            "--focal-px",
            "300",
        ],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r = Reference::load(&out).unwrap();
    let text = std::fs::read_to_string(&out).unwrap();
    assert!(text.lines().any(|l| l == vservo_reference::HEADER));
    assert_eq!(r.metadata().focal_px, Some(300.0));
    assert!((r.metadata().period_s - 0.125).abs() < 1e-12);
    let (exy, es, et) = max_errors(&r, &truth(&spiral));
    assert!(exy < 0.5 && es < 0.3 && et < 0.3, "{exy} {es} {et}");
    for f in ["xi_ref.svg", "xi_ref.png", "dxi_ref.svg", "dxi_ref.png"] {
        let len = std::fs::metadata(d.join("plots").join(f))
            .map(|m| m.len())
            .unwrap_or(0);
        assert!(len > 1000, "figure {f} missing or empty");
    }
    // The same frames as Y4M (4:2:0 and mono): the Y plane is all that is read, so ξ is the same.
    for mono in [false, true] {
        let y4m = d.join(if mono { "mono.y4m" } else { "c420.y4m" });
        write_y4m(&spiral, 20, mono, &y4m);
        let out2 = d.join("ref_y4m.csv");
        let o = extract(&y4m, &out2, &["--filter", "savitzky-golay:11:2"]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let r2 = Reference::load(&out2).unwrap();
        assert_eq!(r2.len(), 20);
        assert!(
            (r2.metadata().period_s - 0.125).abs() < 1e-12,
            "period from F8:1"
        );
        for (a, b) in r2.samples().iter().zip(r.samples()) {
            assert_eq!(a.xi, b.xi);
        }
    }
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn extract_from_lossy_mp4_meets_the_spiral_bound() {
    require_ffmpeg();
    let spiral = bank().join("videos/spiral");
    let d = tmp("mp4");
    let mp4 = d.join("spiral.mp4");
    encode_at_8_fps(
        &spiral,
        &["-c:v", "libx264", "-crf", "18", "-pix_fmt", "yuv420p"],
        &mp4,
    );
    let out = d.join("ref.csv");
    let o = extract(&mp4, &out, &[]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r = Reference::load(&out).unwrap();
    assert!(
        (r.metadata().period_s - 0.125).abs() < 1e-9,
        "rate from ffprobe"
    );
    let (exy, es, et) = max_errors(&r, &truth(&spiral));
    println!(
        "spiral from MP4 (libx264 crf 18): max |e_xy| {exy:.3} px, |e_scale| {es:.3} %, |e_theta| {et:.3} deg"
    );
    assert!(exy < 0.5 && es < 0.3 && et < 0.3, "{exy} {es} {et}");
    std::fs::remove_dir_all(&d).unwrap();
}

/// Runs a bad input: non-zero exit, one stderr line containing `needle`, no output file and
/// nothing left in the output folder.
fn assert_rejected(input: &Path, needle: &str) {
    let d = tmp("out");
    let out = d.join("ref.csv");
    let o = extract(input, &out, &[]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "accepted {}", input.display());
    assert_eq!(err.trim_end().lines().count(), 1, "not one line: {err}");
    assert!(err.contains(needle), "`{err}` does not name `{needle}`");
    assert!(listing(&d).is_empty(), "left {:?}", listing(&d));
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn extract_rejects_bad_input_with_one_line_and_no_output() {
    let spiral = bank().join("videos/spiral");
    let d = tmp("bad");
    // Empty folder.
    let empty = d.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    assert_rejected(&empty, "no frame found");
    // Unreadable frame: the third file is not an image.
    let unreadable = d.join("unreadable");
    std::fs::create_dir_all(&unreadable).unwrap();
    for i in 0..4 {
        std::fs::copy(
            spiral.join(format!("frame_{i:04}.png")),
            unreadable.join(format!("f{i}.png")),
        )
        .unwrap();
    }
    std::fs::write(unreadable.join("f2.png"), b"not a png").unwrap();
    assert_rejected(&unreadable, "f2.png: frame 2");
    // Mismatched frame: frame 3 has another size.
    let mismatched = d.join("mismatched");
    std::fs::create_dir_all(&mismatched).unwrap();
    for i in 0..4 {
        std::fs::copy(
            spiral.join(format!("frame_{i:04}.png")),
            mismatched.join(format!("f{i}.png")),
        )
        .unwrap();
    }
    image::GrayImage::from_fn(300, 280, |x, y| {
        image::Luma([((x * 7 + y * 13) % 251) as u8])
    })
    .save(mismatched.join("f3.png"))
    .unwrap();
    assert_rejected(
        &mismatched,
        "f3.png: frame 3 is 300x280 but frame 0 is 256x256",
    );
    // Truncated Y4M: cut in the middle of frame 4.
    let y4m = d.join("cut.y4m");
    write_y4m(&spiral, 6, false, &y4m);
    let bytes = std::fs::read(&y4m).unwrap();
    let header = bytes.iter().position(|&b| b == b'\n').unwrap() + 1;
    let frame = 6 + 256 * 256 * 3 / 2;
    std::fs::write(&y4m, &bytes[..header + 4 * frame + 1000]).unwrap();
    assert_rejected(&y4m, "cut.y4m: frame 4 is truncated");
    // A file ffmpeg rejects.
    require_ffmpeg();
    let junk = d.join("junk.mp4");
    std::fs::write(&junk, vec![0x5au8; 5000]).unwrap();
    assert_rejected(&junk, "junk.mp4: ffmpeg failed");
    // A missing input.
    assert_rejected(&d.join("missing.mp4"), "missing.mp4");
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn extract_unregistrable_frame_fails_with_its_index_or_is_interpolated_with_skip_bad() {
    let spiral = bank().join("videos/spiral");
    let d = tmp("unreg");
    let frames = d.join("frames");
    std::fs::create_dir_all(&frames).unwrap();
    for i in 0..12 {
        std::fs::copy(
            spiral.join(format!("frame_{i:04}.png")),
            frames.join(format!("f{i:02}.png")),
        )
        .unwrap();
    }
    // Frame 6 shows another texture entirely (a different pattern): no peak against anything.
    let mut s = 99u32;
    image::GrayImage::from_fn(256, 256, |_, _| {
        s = s.wrapping_mul(1664525).wrapping_add(1013904223);
        image::Luma([(s >> 24) as u8])
    })
    .save(frames.join("f06.png"))
    .unwrap();
    assert_rejected(&frames, "f06.png: frame 6: cannot be registered");
    let out = d.join("ref.csv");
    let o = extract(&frames, &out, &["--skip-bad"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r = Reference::load(&out).unwrap();
    let s = r.samples();
    assert!(s[6].interpolated && s.iter().filter(|s| s.interpolated).count() == 1);
    // Interpolated halfway between its neighbours, not a jump.
    let mid = (s[5].xi.0 + s[7].xi.0) / 2.0;
    assert!((s[6].xi.0 - mid).norm() < 1e-9);
    let (exy, _, _) = max_errors(&r, &truth(&spiral)[..12]);
    assert!(exy < 1.0, "{exy}");
    std::fs::remove_dir_all(&d).unwrap();
}

/// The filter (and the other settings) can be chosen in a config file (DESIGN.md §3); the
/// shipped config/extract.toml is valid; a flag wins over the file; an unknown key is an error
/// naming the file and line.
#[test]
fn extract_takes_its_settings_from_a_config_file() {
    let spiral = bank().join("videos/spiral");
    let d = tmp("config");
    let y4m = d.join("short.y4m");
    write_y4m(&spiral, 12, true, &y4m);
    let shipped = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/extract.toml");
    let out = d.join("shipped.csv");
    let o = extract(&y4m, &out, &["--config", shipped.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(
        Reference::load(&out).unwrap().metadata().filter.to_string(),
        "moving-average:10"
    );

    let cfg = d.join("extract.toml");
    std::fs::write(&cfg, "filter = \"centred:5\"\nfocal-length-px = 300.0\n").unwrap();
    let out = d.join("centred.csv");
    let o = extract(&y4m, &out, &["--config", cfg.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r = Reference::load(&out).unwrap();
    assert_eq!(r.metadata().filter.to_string(), "centred:5");
    assert_eq!(r.metadata().focal_px, Some(300.0));
    let o = extract(
        &y4m,
        &out,
        &["--config", cfg.to_str().unwrap(), "--filter", "none"],
    );
    assert!(o.status.success());
    assert_eq!(
        Reference::load(&out).unwrap().metadata().filter.to_string(),
        "none"
    );

    // The lens fixed after the first frames (the shipped default), or estimated with every
    // registration; a count out of range is one line naming it.
    std::fs::write(&cfg, "lens-frames = 4\n").unwrap();
    let o = extract(&y4m, &out, &["--config", cfg.to_str().unwrap()]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("the median of 4 registrations"), "{err}");
    assert!(Reference::load(&out).unwrap().metadata().lens_k.is_some());
    let o = extract(&y4m, &out, &["--lens-frames", "0"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("estimated with every registration"), "{err}");
    assert_eq!(Reference::load(&out).unwrap().metadata().lens_k, None);
    // A bad settings file: one line naming what is wrong, and no output.
    let rejected = |text: &str| {
        std::fs::write(&cfg, text).unwrap();
        let o = extract(
            &y4m,
            &d.join("bad.csv"),
            &["--config", cfg.to_str().unwrap()],
        );
        assert!(!o.status.success());
        let err = String::from_utf8_lossy(&o.stderr).into_owned();
        assert_eq!(err.trim_end().lines().count(), 1, "{err}");
        assert!(!d.join("bad.csv").exists());
        err
    };
    let err = rejected("lens-frames = 5000\n");
    assert!(err.contains("lens-frames = 5000"), "{err}");
    let err = rejected("size = 256\nfliter = \"none\"\n");
    assert!(
        err.contains("extract.toml:2") && err.contains("fliter"),
        "{err}"
    );
    std::fs::remove_dir_all(&d).ok();
}

/// Issue 14: the workshop teaching video of the realism bank (light dimming and moving, motion
/// blur, a hand over frames 40-55, JPEG, vignetting, noise) stays within 1 px, 0.5 % and 0.5°
/// of its truth at every frame that is not occluded; an occluded frame is within those bounds
/// too or marked interpolated. Skips on the repository's subset of the bank, which has no video;
/// fails when `VSERVO_REALISM_BANK` names a bank without it.
#[test]
fn extract_of_the_workshop_video_stays_within_issue_14_bounds() {
    let Some(realism) = vservo_testkit::pairs::realism_bank() else {
        return;
    };
    let video = realism.join("videos/workshop");
    if !video.join("truth.csv").is_file() {
        // A bank named by VSERVO_REALISM_BANK must hold it; the in-repository subset holds
        // no video (the fresh-clone run).
        let msg = format!("no workshop video at {}", video.display());
        assert!(
            std::env::var_os("VSERVO_REALISM_BANK").is_none(),
            "{msg} (VSERVO_REALISM_BANK names the full bank)"
        );
        println!("SKIPPED: {msg}");
        return;
    }
    let truth_xi = truth(&video);
    let csv = std::fs::read_to_string(video.join("truth.csv")).unwrap();
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let col = header
        .iter()
        .position(|h| *h == "occluded")
        .expect("occluded column");
    let occluded: Vec<bool> = csv
        .lines()
        .skip(1)
        .filter(|l| !l.trim().is_empty())
        .map(|l| l.split(',').nth(col) == Some("1"))
        .collect();
    let d = tmp("workshop");
    let out = d.join("ref.csv");
    let o = extract(&video, &out, &["--skip-bad"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r = Reference::load(&out).unwrap();
    assert_eq!(r.len(), truth_xi.len());
    let (mut worst, mut worst_occluded) = ([0.0f64; 3], [0.0f64; 3]);
    let mut misses = Vec::new();
    for (k, ((s, t), &occ)) in r.samples().iter().zip(&truth_xi).zip(&occluded).enumerate() {
        let x = &s.xi.0;
        let e = [
            (x[0] - t[0]).hypot(x[1] - t[1]),
            ((x[2] / t[2] - 1.0) * 100.0).abs(),
            (x[3] - t[3]).to_degrees().abs(),
        ];
        let m = if occ { &mut worst_occluded } else { &mut worst };
        for (a, b) in m.iter_mut().zip(e) {
            *a = a.max(b);
        }
        let within = e[0] < 1.0 && e[1] < 0.5 && e[2] < 0.5;
        if !(within || occ && s.interpolated) {
            misses.push(format!(
                "frame {k}{}: {:.3} px, {:.3} %, {:.3} deg",
                if occ { " (occluded)" } else { "" },
                e[0],
                e[1],
                e[2]
            ));
        }
    }
    println!(
        "workshop: not occluded max {:.3} px, {:.3} %, {:.3} deg; occluded max {:.3} px, {:.3} %, \
         {:.3} deg; {} interpolated",
        worst[0],
        worst[1],
        worst[2],
        worst_occluded[0],
        worst_occluded[1],
        worst_occluded[2],
        r.samples().iter().filter(|s| s.interpolated).count()
    );
    assert!(
        misses.is_empty(),
        "outside 1 px / 0.5 % / 0.5 deg: {misses:?}"
    );
    std::fs::remove_dir_all(&d).unwrap();
}

/// Issue 14: `vservo extract` estimates the camera's tilt off the plane normal and warns past
/// `--max-tilt-deg` (default 2°). Two-frame "videos" of the realism bank's pairs: a tilted
/// mount (2-5°) warns, an untilted one reports its small tilt, and without a focal length the
/// tilt is not estimated (and said so).
#[test]
fn extract_estimates_the_camera_tilt_and_warns_past_the_bound() {
    let Some(dir) = vservo_testkit::pairs::realism_bank() else {
        return;
    };
    let pairs = vservo_testkit::pairs::load(&dir);
    let d = tmp("tilt");
    for (group, warns) in [("tilt", true), ("illumination", false)] {
        let p = pairs
            .iter()
            .find(|p| p.group == group)
            .unwrap_or_else(|| panic!("no {group} pair in {}", dir.display()));
        let video = d.join(group);
        std::fs::create_dir_all(&video).unwrap();
        for (name, px) in [("000.png", &p.key), ("001.png", &p.cur)] {
            image::GrayImage::from_raw(p.w as u32, p.h as u32, px.clone())
                .unwrap()
                .save(video.join(name))
                .unwrap();
        }
        let out = d.join(format!("{group}.csv"));
        let o = extract(&video, &out, &["--focal-px", "300"]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(o.status.success(), "{err}");
        assert_eq!(
            err.contains("warning: the camera is tilted"),
            warns,
            "{group}: {err}"
        );
        assert!(err.contains("off the plane normal"), "{group}: {err}");
        // A bound above the tilt: no warning.
        let o = extract(&video, &out, &["--focal-px", "300", "--max-tilt-deg", "10"]);
        assert!(!String::from_utf8_lossy(&o.stderr).contains("warning: the camera is tilted"));
        let o = extract(&video, &out, &[]);
        assert!(
            String::from_utf8_lossy(&o.stderr).contains("not estimated: no focal length"),
            "{}",
            String::from_utf8_lossy(&o.stderr)
        );
    }
    std::fs::remove_dir_all(&d).ok();
}

/// Issue 14: a teaching video with a variable frame rate (a phone's) keeps its real frame
/// times (ffmpeg's pts): frames of the spiral with some dropped, their times in an MKV, come
/// out at their own times, each ξ the truth of its own frame; `--period` makes the times
/// `k·period` instead.
#[test]
fn extract_keeps_the_real_frame_times_of_a_variable_rate_video() {
    require_ffmpeg();
    let spiral = bank().join("videos/spiral");
    let truth = truth(&spiral);
    let d = tmp("vfr");
    // Frames 0..24 of the spiral without every third from 3: gaps of 125 and 250 ms.
    let kept: Vec<usize> = (0..24).filter(|k| k % 3 != 0 || *k == 0).collect();
    // The frames at 8 fps, then a `select` that drops every third from 3 and keeps the
    // others' timestamps (a variable-rate stream in an MKV, lossless).
    let mkv = d.join("vfr.mkv");
    encode_at_8_fps(
        &spiral,
        &[
            "-vf",
            "select='lt(n\\,24)*(eq(n\\,0)+gt(mod(n\\,3)\\,0))'",
            "-fps_mode",
            "vfr",
            "-c:v",
            "ffv1",
            "-pix_fmt",
            "gray",
        ],
        &mkv,
    );
    let out = d.join("ref.csv");
    let o = extract(&mkv, &out, &[]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(err.contains("frame times the video's own"), "{err}");
    let r = Reference::load(&out).unwrap();
    assert_eq!(
        r.len(),
        kept.len(),
        "one row per frame of the video, none duplicated"
    );
    let mut worst = 0.0f64;
    for (s, &k) in r.samples().iter().zip(&kept) {
        assert!(
            (s.t - k as f64 * 0.125).abs() < 2e-3,
            "frame {k}: t {} s",
            s.t
        );
        let t = truth[k];
        worst = worst.max((s.xi.0[0] - t[0]).hypot(s.xi.0[1] - t[1]));
    }
    println!("variable-rate spiral: max |e_xy| {worst:.3} px at the frames' own times");
    assert!(worst < 0.2, "{worst}");
    // A period given by hand: k·period.
    let o = extract(&mkv, &out, &["--period", "0.125"]);
    assert!(o.status.success());
    let r = Reference::load(&out).unwrap();
    assert!((r.samples()[3].t - 0.375).abs() < 1e-9);
    std::fs::remove_dir_all(&d).ok();
}
