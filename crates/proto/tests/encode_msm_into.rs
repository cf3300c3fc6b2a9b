//! The allocation-free MSM encoder (`msm_encode::encode_msm_into`,
//! `MsmEncoder::encode_into`) on real epochs of every recorded MSM file
//! (GPS, GLONASS, Galileo, QZSS and BeiDou; MSM4 and MSM7): the frames it
//! appends are the payloads of `encode_msm_payloads` framed by
//! `frame::encode_frame` (RTCM 10403.3 section 4: header, length, CRC-24Q),
//! the frame scanner finds exactly them, one encoder reused over epochs
//! and systems in any order gives the bytes of a fresh one, and an error
//! leaves the buffer as it was.

mod encode_support;

use cnrtk_gnss::{ObsEpoch, System};
use cnrtk_proto::frame::{encode_frame, FrameScanner};
use cnrtk_proto::msm::MsmKind;
use cnrtk_proto::msm_encode::{
    encode_msm, encode_msm_into, encode_msm_payloads, MsmEncodeOptions, MsmEncoder,
};
use encode_support::{decode_stream, rtcm_files};

const SYSTEMS: [System; 5] = [
    System::Gps,
    System::Glonass,
    System::Galileo,
    System::Qzss,
    System::BeiDou,
];

/// Up to 40 epochs of each recorded file that has MSM epochs.
fn real_epochs() -> Vec<ObsEpoch> {
    let mut out = Vec::new();
    for path in rtcm_files() {
        let name = path.to_string_lossy();
        if name.ends_with(".md") || name.ends_with(".txt") {
            continue;
        }
        out.extend(decode_stream(&path, 40).epochs);
    }
    out
}

#[test]
fn appended_frames_are_the_framed_payloads_and_scan_back() {
    let epochs = real_epochs();
    let mut frames_seen = 0;
    let mut refused = 0;
    let mut systems_seen = std::collections::BTreeSet::new();
    for (k, e) in epochs.iter().enumerate() {
        for system in SYSTEMS {
            for kind in [MsmKind::Msm4, MsmKind::Msm7] {
                let opts = MsmEncodeOptions {
                    more_systems_follow: k % 2 == 0,
                    skip_unsupported_signals: true,
                    iods: (k % 8) as u8,
                    ..MsmEncodeOptions::default()
                };
                let mut got = b"before".to_vec();
                let Ok(payloads) = encode_msm_payloads(e, system, kind, e.station_id, &opts) else {
                    // Some receivers' phases lie outside the MSM window.
                    assert!(
                        encode_msm_into(e, system, kind, e.station_id, &opts, &mut got).is_err()
                    );
                    assert_eq!(got, b"before");
                    refused += 1;
                    continue;
                };
                let mut want = b"before".to_vec();
                for p in &payloads {
                    want.extend(encode_frame(p).expect("frames"));
                }
                let n = encode_msm_into(e, system, kind, e.station_id, &opts, &mut got)
                    .expect("encodes as the payloads did");
                assert_eq!(n, payloads.len());
                assert_eq!(got, want, "{system:?} {kind:?} {}", e.time);
                let frames = encode_msm(e, system, kind, e.station_id, &opts).expect("encodes");
                assert_eq!(frames.concat(), want[6..]);
                let mut scanner = FrameScanner::new();
                scanner.push(&got[6..]);
                for p in &payloads {
                    let f = scanner.next_frame().expect("a CRC-valid frame");
                    assert_eq!(&f.payload, p);
                }
                assert!(scanner.next_frame().is_none());
                frames_seen += n;
                if n > 0 {
                    systems_seen.insert(system);
                }
            }
        }
    }
    eprintln!(
        "{} epochs, {frames_seen} frames, {refused} refused",
        epochs.len()
    );
    assert!(frames_seen > 2000, "{frames_seen}");
    assert_eq!(systems_seen.len(), SYSTEMS.len(), "{systems_seen:?}");
}

#[test]
fn a_reused_encoder_gives_the_bytes_of_a_fresh_one() {
    let epochs = real_epochs();
    let mut reused = MsmEncoder::new();
    let mut buf = Vec::new();
    let mut compared = 0;
    // Epochs from the end backwards, systems and kinds interleaved: nothing
    // of one call may show in the next.
    for (k, e) in epochs.iter().rev().enumerate() {
        let system = SYSTEMS[k % SYSTEMS.len()];
        let kind = if k % 3 == 0 {
            MsmKind::Msm4
        } else {
            MsmKind::Msm7
        };
        let opts = MsmEncodeOptions {
            skip_unsupported_signals: true,
            ..MsmEncodeOptions::default()
        };
        buf.clear();
        let r = reused.encode_into(e, system, kind, e.station_id, &opts, &mut buf);
        let mut fresh = Vec::new();
        let f = MsmEncoder::new().encode_into(e, system, kind, e.station_id, &opts, &mut fresh);
        assert_eq!(r.is_ok(), f.is_ok());
        assert_eq!(buf, fresh, "{system:?} {kind:?} {}", e.time);
        compared += usize::from(!buf.is_empty());
    }
    assert!(compared > 200, "{compared}");
}

#[test]
fn an_error_leaves_the_buffer_as_it_was() {
    let epochs = real_epochs();
    let e = epochs
        .iter()
        .find(|e| {
            e.sats
                .iter()
                .filter(|s| s.sat.system == System::Gps)
                .count()
                > 4
        })
        .expect("a GPS epoch");
    let ok = MsmEncodeOptions {
        skip_unsupported_signals: true,
        ..MsmEncodeOptions::default()
    };
    let mut buf = b"kept".to_vec();
    encode_msm_into(e, System::Gps, MsmKind::Msm7, 1, &ok, &mut buf).expect("encodes");
    let after_one = buf.clone();
    assert!(after_one.len() > 4 + 6);
    // A field that does not fit is found only while writing the header of
    // the first message, after every satellite was prepared.
    let bad = MsmEncodeOptions { iods: 8, ..ok };
    assert!(encode_msm_into(e, System::Gps, MsmKind::Msm7, 1, &bad, &mut buf).is_err());
    assert_eq!(buf, after_one);
    // A phase far from the range fails in the satellite records.
    let mut far = e.clone();
    for s in far.sats.iter_mut().filter(|s| s.sat.system == System::Gps) {
        for o in &mut s.signals {
            o.phase_cycles = o.phase_cycles.map(|c| c + 1e9);
        }
    }
    assert!(encode_msm_into(&far, System::Gps, MsmKind::Msm7, 1, &ok, &mut buf).is_err());
    assert_eq!(buf, after_one);
    assert!(encode_msm_into(e, System::Gps, MsmKind::Msm7, 4096, &ok, &mut buf).is_err());
    assert_eq!(buf, after_one);
}
