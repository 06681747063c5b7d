//! The GPU runtime: adapter selection errors, timing, recording many kernels in one submission.
use crate::common;

use bevdilation::ops::elementwise::{map, Act};
use bevdilation::{DType, Error, Gpu, GpuOptions};
use common::gpu;

#[test]
fn unknown_adapter_name_is_a_clear_error() {
    let opts = GpuOptions { adapter: Some("no-such-adapter-xyz".into()), ..Default::default() };
    match Gpu::with_options(&opts) {
        Err(Error::NoAdapter(msg)) => assert!(msg.contains("no-such-adapter-xyz"), "{msg}"),
        other => panic!("expected NoAdapter, got {other:?}"),
    }
    let text = Error::NoAdapter(String::new()).to_string();
    assert!(text.contains("mesa-vulkan-drivers"), "the error says how to install lavapipe: {text}");
}

#[test]
fn kernels_chain_in_one_submission_and_are_timed() {
    let gpu = gpu();
    let x = gpu.upload(&[-1.0f32, 2.0, -3.0, 4.0], &[4]).unwrap();
    let y = gpu.zeros(&[4], DType::F32).unwrap();
    let z = gpu.zeros(&[4], DType::F32).unwrap();
    // relu then exp: the second kernel must see the first one's writes.
    let k1 = map(gpu, Act::Relu, &x, &y).unwrap();
    let k2 = map(gpu, Act::Exp, &y, &z).unwrap();
    gpu.run(&[&k1, &k2]).unwrap();
    let want = [1.0, 2.0f32.exp(), 1.0, 4.0f32.exp()];
    common::assert_close(gpu, &z, &want, bevdilation::reference::Tol { abs: 0.0, rel: 1e-6 }, "relu then exp");
    let times = gpu.run_profiled(&[&k1, &k2]).unwrap();
    assert_eq!(times.len(), 2);
    assert!(times.iter().all(|t| t.ms >= 0.0 && t.ms < 10_000.0), "{times:?}");
    assert_eq!(times[0].timestamp, gpu.has_timestamps());
}

#[test]
fn tensor_windows_and_transfers_are_checked() {
    let gpu = gpu();
    let t = gpu.upload(&[1u32, 2, 3, 4, 5], &[5]).unwrap();
    assert_eq!(gpu.download::<u32>(&t.view(1, &[3]).unwrap()).unwrap(), vec![2, 3, 4]);
    assert!(t.view(3, &[3]).is_err(), "window past the end");
    assert!(gpu.download::<f32>(&t).is_err(), "wrong element type");
    assert!(gpu.upload(&[1.0f32; 3], &[2, 2]).is_err(), "length mismatch");
    let too_big = gpu.limits().max_storage_buffer_binding_size as usize / 4 + 1;
    match gpu.zeros(&[too_big], DType::F32) {
        Err(Error::Limit { name, .. }) => assert!(name.contains("max_storage_buffer_binding_size")),
        other => panic!("expected a limit error, got {other:?}"),
    }
}

#[test]
fn counters_track_live_memory_submissions_and_syncs() {
    // Its own device: other tests of this binary allocate concurrently on the shared one.
    let gpu = Gpu::new().unwrap();
    let before = gpu.counters();
    let t = gpu.zeros(&[1000], DType::F32).unwrap();
    let view = t.view(10, &[20]).unwrap();
    let c = gpu.counters();
    assert_eq!(c.live_bytes - before.live_bytes, 4000, "a tensor's buffer is live");
    assert!(c.peak_bytes >= c.live_bytes);
    drop(t);
    assert_eq!(gpu.counters().live_bytes - before.live_bytes, 4000, "a view keeps the buffer alive");
    drop(view);
    assert_eq!(gpu.counters().live_bytes, before.live_bytes, "freed with its last view");
    assert!(gpu.counters().peak_bytes >= before.live_bytes + 4000, "the peak remembers");

    let x = gpu.upload(&[1.0f32, -2.0, 3.0, -4.0], &[4]).unwrap();
    let y = gpu.zeros(&[4], DType::F32).unwrap();
    let k = map(&gpu, Act::Relu, &x, &y).unwrap();
    let start = gpu.counters();
    gpu.run(&[&k, &k]).unwrap();
    let _ = gpu.download::<f32>(&y).unwrap();
    let d = gpu.counters() - start;
    assert_eq!((d.submissions, d.syncs), (2, 1), "one run, one download (its copy and its wait)");
}

/// The activation pool on a chain x -> y -> z -> w -> out of ReLU/identities: y (kernels 0-1) and w
/// (kernels 2-3) never live at once and share a buffer, z gets another; the results are the
/// unpooled ones although the shared buffers start full of NaN bits. A pooled tensor the host
/// writes before `finish`, or that a kernel outside the list binds, gets a buffer of its own.
#[test]
fn activation_pool_shares_buffers_of_disjoint_lifetimes() {
    let gpu = Gpu::new().unwrap();
    let x = gpu.upload(&[1.0f32, -2.0, 3.0, -4.0], &[4]).unwrap();
    let out = gpu.zeros(&[4], DType::F32).unwrap();
    let pool = gpu.activation_pool().unwrap();
    assert!(gpu.activation_pool().is_err(), "one pool at a time");
    let [y, z, w] = [(); 3].map(|_| gpu.zeros(&[4], DType::F32).unwrap());
    let host = gpu.zeros(&[4], DType::F32).unwrap();
    gpu.write(&host, &[5.0f32; 4]).unwrap();
    let aside = gpu.zeros(&[4], DType::F32).unwrap();
    let ks = [
        map(&gpu, Act::Relu, &x, &y).unwrap(),
        map(&gpu, Act::None, &y, &z).unwrap(),
        map(&gpu, Act::None, &z, &w).unwrap(),
        map(&gpu, Act::Relu, &w, &out).unwrap(),
    ];
    let v = gpu.zeros(&[4], DType::F32).unwrap();
    let outside = map(&gpu, Act::Relu, &aside, &v).unwrap();
    let before = gpu.counters().live_bytes;
    let s = pool.finish(&ks.iter().collect::<Vec<_>>(), &[], Some(u32::MAX)).unwrap();
    assert_eq!((s.tensors, s.slots, s.slot_bytes, s.live_bytes), (3, 2, 32, 32), "{s:?}");
    assert_eq!(s.dedicated, 2, "the kernel outside the list keeps its tensors apart: {s:?}");
    assert_eq!(gpu.counters().live_bytes - before, 32 + 32, "two slots and two buffers of their own");
    let report = gpu.memory_report(3);
    assert_eq!(report.by_scope.iter().find(|s| s.0 == "activation pool").map(|s| (s.1, s.2)), Some((32, 2)));
    assert_eq!(report.top.len(), 3);
    gpu.run(&ks.iter().collect::<Vec<_>>()).unwrap();
    assert_eq!(gpu.download::<f32>(&out).unwrap(), vec![1.0, 0.0, 3.0, 0.0]);
    assert_eq!(gpu.download::<f32>(&host).unwrap(), vec![5.0; 4], "written before finish: its own buffer");
    drop(outside);
}

/// A prepared readback reads the tensor's current values every time (a window, then an empty one).
#[test]
fn readback_reads_current_values() {
    let gpu = gpu();
    let t = gpu.upload(&[1u32, 2, 3, 4, 5], &[5]).unwrap();
    let r = gpu.readback::<u32>(&t.view(1, &[3]).unwrap()).unwrap();
    assert_eq!(r.read(gpu).unwrap(), vec![2, 3, 4]);
    gpu.write(&t, &[9u32, 8, 7, 6, 5]).unwrap();
    assert_eq!(r.read(gpu).unwrap(), vec![8, 7, 6], "the same staging buffer, new values");
    assert!(gpu.readback::<f32>(&t).is_err(), "wrong element type");
    assert!(gpu.readback::<u32>(&t.view(0, &[0]).unwrap()).unwrap().read(gpu).unwrap().is_empty());
}
