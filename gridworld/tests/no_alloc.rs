//! The batched step allocates nothing (SPEC §1 speed goal, issue: "a test that counts
//! allocations"). A counting global allocator wraps the system one and counts only the
//! allocations of the thread being measured: the test harness's own thread may allocate while a
//! test runs. Seen once in CI under load: 4 allocations counted in a run that is deterministic
//! (fixed seed and actions) and counts 0 every other time, so they were not the step's.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

use gridworld::task::{BatchEnv, BatchObs, PersonFollowingConfig};
use gridworld::{Action, MiniGrid, MiniGridConfig};

struct Counting;

static ALLOCS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    /// Whether this thread's allocations are being counted (no destructor, so readable always).
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

fn count() {
    if COUNTING.try_with(Cell::get).unwrap_or(false) {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
    }
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations_during(f: impl FnOnce()) -> usize {
    let before = ALLOCS.load(Ordering::SeqCst);
    COUNTING.with(|c| c.set(true));
    f();
    COUNTING.with(|c| c.set(false));
    ALLOCS.load(Ordering::SeqCst) - before
}

#[test]
fn stepping_allocates_nothing() {
    for see_through in [true, false] {
        let cfg = PersonFollowingConfig { see_through, ..PersonFollowingConfig::default() };
        let b = 16;
        let mut env = BatchEnv::new(cfg, b, 11).unwrap();
        let mut out = BatchObs::new(&cfg, b);
        let mut actions = vec![0u8; b];
        let mut x = 0x9e3779b97f4a7c15u64;
        let mut next = move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x % 4) as u8
        };
        let (mut resets, mut steps) = (0, 0);
        let n = allocations_during(|| {
            for _ in 0..20_000 {
                actions.iter_mut().for_each(|a| *a = next());
                env.step(&actions, &mut out).unwrap();
                resets += (0..b).filter(|&i| out.obs.flag(i, obs::flags::IS_FIRST)).count();
                steps += b;
            }
        });
        assert!(resets > 100, "the run must include many auto-resets, got {resets}");
        assert_eq!(n, 0, "{n} allocations in {steps} batched steps (see_through={see_through})");
    }

    let layout =
        gridworld::Layout::parse("########\n#>.....#\n#..K.B.#\n#.#D#..#\n#..X..G#\n########\n").unwrap();
    let mut mg = MiniGrid::from_layout(&layout, MiniGridConfig::default()).unwrap();
    let mut img = vec![0u8; mg.image_len()];
    let n = allocations_during(|| {
        for i in 0..10_000u32 {
            mg.step(Action::from_id((i * 7 % 11 % 7) as u8).unwrap());
            mg.observe(&mut img);
        }
    });
    assert_eq!(n, 0, "{n} allocations in MiniGrid steps");
}
