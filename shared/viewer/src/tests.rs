use super::*;
use posepipe_config::record::ResultFields;

fn record(status: Status) -> ObjectRecord {
    let mut pose = vec![0.0; 16];
    for i in [0, 5, 10, 15] {
        pose[i] = 1.0;
    }
    pose[11] = 0.8;
    let mut candidate = pose.clone();
    candidate[3] = 0.01;
    ObjectRecord {
        seq: 3,
        scene_id: 1,
        im_id: 7,
        obj_index: 2,
        obj_id: 5,
        score: 0.75,
        stage1: Some((4, 0.5)),
        gt_obj_id: 6,
        gt_visib_fract: 0.9,
        gt_bbox: [10, 20, 30, 40],
        bbox: [11, 21, 30, 40],
        gt_camera_from_model: pose.clone(),
        state: ObjectState::Dispatched,
        classify_ms: 4.0,
        boxes_classified: 1,
        trace: Default::default(),
        result: Some(ResultFields {
            status,
            reason: String::new(),
            worker: 1,
            attempt: 1,
            view: 1,
            inliers: 40,
            correspondences: 300,
            coarse_rmse_m: 0.004,
            coarse_fitness: 0.5,
            coarse_inlier_rmse_m: 0.005,
            color_agreement: Some(0.625),
            scene_keypoints: 90,
            candidates: 2,
            refined: true,
            icp_start: 0,
            icp_fitness: 0.8,
            icp_rmse_m: 0.003,
            prepare_ms: 5.0,
            coarse_ms: 20.0,
            icp_ms: 3.0,
            camera_from_model: pose,
            tracking: Some(Tracked::Check),
            track_id: Some(9),
            coarse_candidates: vec![candidate, vec![f64::NAN; 16]],
        }),
    }
}

#[test]
fn a_record_shows_its_pose_candidates_truth_and_why() {
    let o = Object::of_record(&record(Status::Found));
    assert_eq!((o.index, o.instance, o.stage1), (2, 5, Some(4)));
    assert_eq!(o.status, Some("found"));
    assert_eq!(o.view, Some(1));
    assert!((o.camera_from_model.unwrap()[(2, 3)] - 0.8).abs() < 1e-12);
    // A candidate that is not a rigid pose is left out, not drawn.
    assert_eq!(o.candidates.len(), 1);
    assert_eq!(o.track, Some((9, Some(Tracked::Check))));
    let t = o.truth.as_ref().unwrap();
    assert_eq!((t.instance, t.bbox), (6, [10, 20, 30, 40]));
    let why = o.why(&Models::default());
    for part in [
        "obj 5",
        "stage 1 said obj 4",
        "view 1 chosen: 40 inliers of 300 feature correspondences, colour agreement 0.62",
        "coarse fitness 0.500, inlier RMSE 5.00 mm",
        "ICP: fitness 0.800, inlier RMSE 3.00 mm",
        "track 9 (check)",
        "truth: obj 6",
    ] {
        assert!(why.contains(part), "{part:?} not in {why}");
    }
}

#[test]
fn an_object_without_a_found_pose_has_none_to_draw() {
    let o = Object::of_record(&record(Status::NotFound));
    assert_eq!(o.status, Some("not_found"));
    assert!(o.camera_from_model.is_none() && o.view.is_none());
    assert_eq!(o.outcome(), "not_found");
}

#[test]
fn a_published_object_keeps_its_pose_only_when_found() {
    let mut p = ObjectResult {
        obj_index: 1,
        obj_id: 3,
        status: ResultStatus::Found as u32,
        state: ObjectState::Dispatched as u32,
        view: 2,
        refined: 1,
        fitness: 0.7,
        coarse_ns: 12_000_000,
        ..Default::default()
    };
    p.camera_from_model[15] = 1.0;
    let o = Object::of_published(&p);
    assert_eq!(
        (o.status, o.view, o.icp),
        (Some("found"), Some(2), Some((0.7, 0.0)))
    );
    assert!(o.camera_from_model.is_some());
    assert!((o.coarse_ms - 12.0).abs() < 1e-9);
    p.status = ResultStatus::NotFound as u32;
    let o = Object::of_published(&p);
    assert!(o.camera_from_model.is_none());
    p.status = 99;
    assert_eq!(Object::of_published(&p).outcome(), "dispatched");
}

/// A frame with an image, its crops from the ground-truth boxes, and a posed object goes into
/// a file (what it holds is checked by the CLI test with `rerun rrd verify` and `print`).
#[test]
fn a_frame_is_written_to_a_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.rrd");
    let (w, h) = (8u32, 6u32);
    let mut payload = vec![128u8; (w * h * 3) as usize];
    payload.extend((0..w * h).flat_map(|_| 800u16.to_le_bytes()));
    let mut header = FrameHeader {
        width: w,
        height: h,
        intrinsics: [10.0, 10.0, 4.0, 3.0],
        depth_scale_m: 0.001,
        gt_count: 1,
        ..Default::default()
    };
    header.gt[0].obj_id = 6;
    header.gt[0].bbox = [1, 1, 4, 3];
    let mut o = Object::of_record(&record(Status::Found));
    o.bbox = [1, 1, 4, 3];
    let mut v = Viewer::open("posepipe-test", &Target::File(path.clone())).unwrap();
    let frame = Frame {
        index: 3,
        capture_ns: Some(5),
        image: Some((&header, &payload)),
        objects: vec![o],
        classify_ms: Some(4.0),
        capture_to_result_ms: Some(20.0),
    };
    let detector = DetectorStage::default();
    assert_eq!(crops(&header, &payload, &detector)[&[1, 1, 4, 3]].len(), 12);
    v.frame(&frame, &Models::default(), Some(&detector))
        .unwrap();
    v.finish().unwrap();
    let bytes = std::fs::read(&path).unwrap();
    assert!(bytes.len() > (w * h * 5) as usize, "{} bytes", bytes.len());
}

#[test]
fn an_address_where_no_viewer_listens_is_refused_not_waited_on() {
    // A port just closed: nothing listens there.
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let addr = format!("rerun+http://127.0.0.1:{port}/proxy");
    let e = Viewer::open("posepipe-test", &Target::Connect(addr.clone()))
        .err()
        .unwrap();
    assert!(matches!(e, OpenError::NoViewer { .. }), "{e}");
    assert!(e.to_string().contains(&addr), "{e}");
    let e = Viewer::open("posepipe-test", &Target::Connect("127.0.0.1".into()))
        .err()
        .unwrap();
    assert!(
        e.to_string().contains("rerun+http://HOST:PORT/proxy"),
        "{e}"
    );
}

#[test]
fn a_secure_address_is_refused_by_name_even_where_something_listens() {
    // A listener is there, so only the scheme can refuse it: the SDK has no TLS provider.
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    for scheme in ["rerun+https", "rerun"] {
        let addr = format!("{scheme}://127.0.0.1:{port}/proxy");
        let e = Viewer::open("posepipe-test", &Target::Connect(addr.clone()))
            .err()
            .unwrap();
        assert!(matches!(e, OpenError::BadAddress { .. }), "{e}");
        assert!(
            e.to_string().contains("https") && e.to_string().contains(&addr),
            "{e}"
        );
    }
    // The same port over plain http is reachable (the check is the scheme, not the port).
    let addr = format!("rerun+http://127.0.0.1:{port}/proxy");
    assert!(super::reachable(&addr).is_ok());
}
