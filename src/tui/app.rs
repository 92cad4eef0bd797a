//! The workbench's state and key handling (the screen is drawn from it by `ui.rs`).

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use ratatui::crossterm::event::{KeyCode, KeyEvent, KeyModifiers};

use super::forms::{Form, FormKind};
use super::jobs::{Job, JobSpec, JobStatus};
use crate::dataset::registry::{self, DatasetEntry};
use crate::experiment::{CellState, ExperimentSpec};
use crate::train::checkpoint::Manifest;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Tab {
    Datasets,
    Checkpoints,
    Experiments,
    Jobs,
}

/// The selected row of each tab's list: `selected[Tab::Jobs]`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Selection([usize; 4]);

impl std::ops::Index<Tab> for Selection {
    type Output = usize;
    fn index(&self, t: Tab) -> &usize {
        &self.0[t.index()]
    }
}

impl std::ops::IndexMut<Tab> for Selection {
    fn index_mut(&mut self, t: Tab) -> &mut usize {
        &mut self.0[t.index()]
    }
}

impl Selection {
    /// Keeps the row of `tab` inside a list of `len` rows.
    pub fn clamp(&mut self, tab: Tab, len: usize) {
        self[tab] = self[tab].min(len.saturating_sub(1));
    }
}

impl Tab {
    pub const ALL: [Tab; 4] = [Tab::Datasets, Tab::Checkpoints, Tab::Experiments, Tab::Jobs];

    pub fn title(self) -> &'static str {
        match self {
            Tab::Datasets => "Datasets",
            Tab::Checkpoints => "Checkpoints",
            Tab::Experiments => "Experiments",
            Tab::Jobs => "Jobs",
        }
    }

    fn index(self) -> usize {
        Tab::ALL.iter().position(|t| *t == self).unwrap_or(0)
    }

    /// The tab to the right (wrapping).
    pub fn next(self) -> Tab {
        Tab::ALL[(self.index() + 1) % Tab::ALL.len()]
    }

    /// The tab to the left (wrapping).
    pub(crate) fn prev(self) -> Tab {
        Tab::ALL[(self.index() + Tab::ALL.len() - 1) % Tab::ALL.len()]
    }

    /// The tab of a digit key (`1` is the first).
    pub(crate) fn of_digit(c: char) -> Option<Tab> {
        let i = c.to_digit(10)? as usize;
        i.checked_sub(1).and_then(|i| Tab::ALL.get(i)).copied()
    }

    /// The keys of this view, for the footer and the help.
    pub fn keys(self) -> &'static [(&'static str, &'static str)] {
        match self {
            Tab::Datasets => &[
                ("g", "generate"),
                ("f", "fetch data"),
                ("t", "train"),
                ("[ ]", "sample"),
                ("r", "refresh"),
            ],
            Tab::Checkpoints => &[
                ("e", "evaluate"),
                ("t", "fine-tune"),
                ("x", "export"),
                ("[ ]", "sample"),
                ("r", "refresh"),
            ],
            Tab::Experiments => &[
                ("s", "start a sweep"),
                ("S", "submit to Slurm"),
                ("r", "refresh"),
            ],
            Tab::Jobs => &[("c", "cancel")],
        }
    }
}

/// The keys of every view that the footer shows after the view's own (80 columns hold them
/// all); the help lists [`GLOBAL_KEYS`].
pub(crate) const FOOTER_KEYS: &[(&str, &str)] = &[("v", "view"), ("?", "help"), ("q", "quit")];

pub(crate) const GLOBAL_KEYS: &[(&str, &str)] = &[
    ("1-4", "views"),
    ("↑↓", "select"),
    ("v", "view recording"),
    ("?", "help"),
    ("q", "quit"),
];

/// A checkpoint folder under `runs/checkpoints/`.
#[derive(Debug, Clone)]
pub struct CheckpointEntry {
    pub name: String,
    pub dir: PathBuf,
    pub manifest: Result<Manifest, String>,
    pub bytes: u64,
    /// Its training curves (empty where the run kept none).
    pub history: Vec<crate::progress::EpochReport>,
}

/// What worker threads compute for the detail panes, by folder: the result, or the error
/// ("computing" while it runs).
pub type Background<T> = Arc<Mutex<HashMap<PathBuf, Result<Arc<T>, String>>>>;

/// Computes `f(dir)` on a worker thread into `cache`, once per folder: `pending` stands there
/// until it is done, then the result or its error (with its causes).
fn compute_once<T: Send + Sync + 'static>(
    cache: &Background<T>,
    dir: &Path,
    pending: &str,
    f: impl FnOnce(&Path) -> anyhow::Result<T> + Send + 'static,
) {
    {
        let Ok(mut c) = cache.lock() else {
            return;
        };
        if c.contains_key(dir) {
            return;
        }
        c.insert(dir.to_path_buf(), Err(pending.into()));
    }
    let (cache, dir) = (cache.clone(), dir.to_path_buf());
    std::thread::spawn(move || {
        let r = f(&dir)
            .map(Arc::new)
            .map_err(|e| crate::cli::error_line(&e));
        if let Ok(mut c) = cache.lock() {
            c.insert(dir, r);
        }
    });
}

/// What the Datasets view shows of a dataset: its statistics and test samples.
#[derive(Debug, Clone)]
pub struct DatasetView {
    pub info: crate::dataset::DatasetInfo,
    pub test: Vec<crate::dataset::Sample>,
}

/// What the Checkpoints view shows: the first test samples of the checkpoint's dataset and
/// the checkpoint's predictions of them.
#[derive(Debug, Clone)]
pub struct CheckpointView {
    pub samples: Vec<crate::dataset::Sample>,
    pub predictions: Vec<crate::dataset::State>,
}

/// Test samples a checkpoint's picture can step through.
pub const BROWSED_SAMPLES: usize = 200;

/// A sweep cell as listed: its name, state and (median, mean) relative error when done.
pub(crate) type CellRow = (String, CellState, Option<(f64, f64)>);

/// A sweep under `runs/experiments/`.
#[derive(Debug, Clone)]
pub struct ExperimentEntry {
    pub name: String,
    pub dir: PathBuf,
    pub spec: Result<ExperimentSpec, String>,
    /// Each cell's name, state and (median, mean) relative error when done.
    pub cells: Vec<CellRow>,
    /// The scheduler's state of submitted cells (when the sweep went to Slurm).
    pub slurm: HashMap<String, String>,
    /// The main tables of its report (`report.json`, written with `report.md` when the sweep
    /// finished or was reported; none for a report written before it was).
    pub tables: Vec<crate::tui::cable_view::ReportTable>,
}

#[derive(Debug, Clone, PartialEq)]
pub enum Mode {
    Normal,
    Help,
    Form(Form),
}

pub struct App {
    pub runs: PathBuf,
    pub tab: Tab,
    pub mode: Mode,
    pub datasets: Vec<DatasetEntry>,
    pub checkpoints: Vec<CheckpointEntry>,
    pub experiments: Vec<ExperimentEntry>,
    pub jobs: Vec<Job>,
    pub selected: Selection,
    /// Dataset statistics and test samples, read off the UI thread (or the error; "computing"
    /// while it runs).
    pub dataset_info: Background<DatasetView>,
    /// A checkpoint's predictions of the first test samples of its dataset, computed off the
    /// UI thread.
    pub checkpoint_view: Background<CheckpointView>,
    /// The sample the cable picture shows (`[` and `]` step through them).
    pub sample: usize,
    /// The recording viewer started with `v` (stopped when the next starts and on exit).
    viewer: Option<crate::children::ChildGroup>,
    pub message: String,
    pub quit: bool,
    job_counter: usize,
    /// The sweep list being read off the UI thread (it asks Slurm, which may be slow).
    scan: Option<std::sync::mpsc::Receiver<Vec<ExperimentEntry>>>,
    /// When the last sweep scan was started.
    last_scan: std::time::Instant,
}

/// How often the Experiments list is read again while the workbench runs (other processes,
/// a sweep in another shell or on Slurm, change it).
pub(crate) const SCAN_EVERY: std::time::Duration = std::time::Duration::from_secs(5);

fn dir_size(p: &Path) -> u64 {
    std::fs::read_dir(p)
        .map(|rd| {
            rd.filter_map(|e| e.ok())
                .map(|e| {
                    e.metadata()
                        .map(|m| if m.is_file() { m.len() } else { 0 })
                        .unwrap_or(0)
                })
                .sum()
        })
        .unwrap_or(0)
}

/// Checkpoints under `runs/checkpoints/`.
pub(crate) fn find_checkpoints(runs: &Path) -> Vec<CheckpointEntry> {
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(runs.join("checkpoints"))
        .map(|rd| {
            rd.filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.is_dir())
                .collect()
        })
        .unwrap_or_default();
    dirs.sort();
    dirs.into_iter()
        .map(|d| CheckpointEntry {
            name: d
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default(),
            manifest: crate::train::checkpoint::read_manifest(&d).map_err(|e| e.to_string()),
            bytes: dir_size(&d),
            history: crate::train::history(&d),
            dir: d,
        })
        .collect()
}

/// Sweeps under `runs/experiments/`.
pub(crate) fn find_experiments(runs: &Path) -> Vec<ExperimentEntry> {
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(runs.join("experiments"))
        .map(|rd| {
            rd.filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.join("spec.json").exists())
                .collect()
        })
        .unwrap_or_default();
    dirs.sort();
    dirs.into_iter()
        .map(|d| {
            let spec = crate::experiment::runner::stored_spec(&d).map_err(|e| e.to_string());
            let cells = match &spec {
                Ok(s) => {
                    let res = crate::experiment::runner::results(&d, s);
                    s.cells()
                        .iter()
                        .map(|c| {
                            let st = crate::experiment::cell_state(&d, &c.id);
                            let m = res
                                .iter()
                                .find(|r| r.id == c.id)
                                .and_then(|r| r.evals.first())
                                .map(|e| (e.median_rel, e.mean_rel));
                            (c.id.clone(), st, m)
                        })
                        .collect()
                }
                Err(_) => vec![],
            };
            let slurm = if d.join("slurm/jobs.json").exists() {
                crate::experiment::slurm::slurm_states(&d)
            } else {
                HashMap::new()
            };
            ExperimentEntry {
                name: d
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default(),
                tables: crate::experiment::report::read_tables(&d).unwrap_or_default(),
                dir: d,
                spec,
                cells,
                slurm,
            }
        })
        .collect()
}

impl App {
    pub fn new(runs: &Path) -> App {
        let mut app = App {
            runs: runs.to_path_buf(),
            tab: Tab::Datasets,
            mode: Mode::Normal,
            datasets: vec![],
            checkpoints: vec![],
            experiments: vec![],
            jobs: vec![],
            selected: Selection::default(),
            dataset_info: Arc::new(Mutex::new(HashMap::new())),
            checkpoint_view: Arc::new(Mutex::new(HashMap::new())),
            sample: 0,
            viewer: None,
            message: String::new(),
            quit: false,
            job_counter: 0,
            scan: None,
            last_scan: std::time::Instant::now(),
        };
        app.refresh();
        app
    }

    /// Starts reading the sweeps (and asking Slurm for their states) on a worker thread,
    /// unless a scan is under way; [`App::take_scan`] takes the result in.
    pub(crate) fn scan_experiments(&mut self) {
        if self.scan.is_some() {
            return;
        }
        let (tx, rx) = std::sync::mpsc::channel();
        let runs = self.runs.clone();
        std::thread::spawn(move || {
            let _ = tx.send(find_experiments(&runs));
        });
        self.scan = Some(rx);
        self.last_scan = std::time::Instant::now();
    }

    /// Takes in a finished sweep scan (never waits for one); starts the next every
    /// [`SCAN_EVERY`]. Returns whether the list changed.
    pub fn take_scan(&mut self) -> bool {
        let mut changed = false;
        if let Some(rx) = &self.scan {
            match rx.try_recv() {
                Ok(list) => {
                    self.experiments = list;
                    self.selected
                        .clamp(Tab::Experiments, self.experiments.len());
                    self.scan = None;
                    changed = true;
                }
                Err(std::sync::mpsc::TryRecvError::Empty) => {}
                Err(std::sync::mpsc::TryRecvError::Disconnected) => self.scan = None,
            }
        }
        if self.scan.is_none() && self.last_scan.elapsed() >= SCAN_EVERY {
            self.scan_experiments();
        }
        changed
    }

    /// Whether a sweep scan is under way.
    pub fn scanning(&self) -> bool {
        self.scan.is_some()
    }

    /// Reads the runs folder again: datasets and checkpoints at once, the sweeps (which ask
    /// Slurm) on a worker thread.
    pub(crate) fn refresh(&mut self) {
        self.datasets = registry::discover(&self.runs, &[]);
        self.checkpoints = find_checkpoints(&self.runs);
        self.scan_experiments();
        for tab in Tab::ALL {
            self.selected.clamp(tab, self.len(tab));
        }
        self.request_info();
    }

    fn len(&self, tab: Tab) -> usize {
        match tab {
            Tab::Datasets => self.datasets.len(),
            Tab::Checkpoints => self.checkpoints.len(),
            Tab::Experiments => self.experiments.len(),
            Tab::Jobs => self.jobs.len(),
        }
    }

    pub fn selection(&self) -> usize {
        self.selected[self.tab]
    }

    pub(crate) fn selected_dataset(&self) -> Option<&DatasetEntry> {
        self.datasets.get(self.selected[Tab::Datasets])
    }

    pub(crate) fn selected_checkpoint(&self) -> Option<&CheckpointEntry> {
        self.checkpoints.get(self.selected[Tab::Checkpoints])
    }

    pub(crate) fn selected_experiment(&self) -> Option<&ExperimentEntry> {
        self.experiments.get(self.selected[Tab::Experiments])
    }

    pub(crate) fn selected_job(&self) -> Option<&Job> {
        self.jobs.get(self.selected[Tab::Jobs])
    }

    /// Starts reading what the current tab's detail pane shows, in the background: the
    /// selected dataset's statistics, and in the Checkpoints view the selected checkpoint's
    /// predictions.
    fn request_info(&self) {
        if self.tab == Tab::Checkpoints {
            self.request_predictions();
        }
        if let Some(d) = self.selected_dataset() {
            compute_once(&self.dataset_info, &d.dir, "computing...", |dir| {
                let ds = crate::dataset::Dataset::load(dir)?;
                Ok(DatasetView {
                    info: crate::dataset::DatasetInfo::of(&ds),
                    test: ds.test,
                })
            });
        }
    }

    /// Starts predicting the selected checkpoint's first test samples in the background.
    fn request_predictions(&self) {
        if let Some(c) = self.selected_checkpoint() {
            compute_once(&self.checkpoint_view, &c.dir, "predicting...", |dir| {
                let (model, man) = crate::train::checkpoint::load(dir)?;
                let ds = crate::dataset::Dataset::load(Path::new(&man.dataset.path))?;
                let samples: Vec<_> = ds.test.into_iter().take(BROWSED_SAMPLES).collect();
                let predictions = model.predict_states(&samples, 64)?;
                Ok(CheckpointView {
                    samples,
                    predictions,
                })
            });
        }
    }

    /// The dataset view of the selection, when it is ready.
    pub fn dataset_view(&self) -> Option<Result<Arc<DatasetView>, String>> {
        let d = self.selected_dataset()?;
        self.dataset_info.lock().ok()?.get(&d.dir).cloned()
    }

    /// The checkpoint view of the selection, when it is ready.
    pub fn checkpoint_view(&self) -> Option<Result<Arc<CheckpointView>, String>> {
        let c = self.selected_checkpoint()?;
        self.checkpoint_view.lock().ok()?.get(&c.dir).cloned()
    }

    /// Samples the picture of this tab steps through.
    fn browsed(&self) -> usize {
        match self.tab {
            Tab::Datasets => self
                .dataset_view()
                .and_then(|v| v.ok())
                .map(|v| v.test.len())
                .unwrap_or(0),
            Tab::Checkpoints => self
                .checkpoint_view()
                .and_then(|v| v.ok())
                .map(|v| v.samples.len())
                .unwrap_or(0),
            _ => 0,
        }
    }

    /// Takes in the jobs' progress; refreshes the lists when a job ends.
    pub fn tick(&mut self) -> bool {
        let mut changed = false;
        let mut ended = false;
        for j in &mut self.jobs {
            let was = j.status.clone();
            changed |= j.poll();
            if was == JobStatus::Running && j.status != JobStatus::Running {
                ended = true;
                self.message = format!("job {} ended: {:?}", j.id, j.status);
            }
        }
        if ended {
            self.refresh();
        }
        changed
    }

    pub(crate) fn start_job(&mut self, spec: JobSpec) {
        self.job_counter += 1;
        let stamp = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        let id = format!("{stamp}-{}", self.job_counter);
        self.message = format!("started job {id}: {}", spec.label());
        self.jobs.push(Job::start(id, spec, &self.runs));
        self.tab = Tab::Jobs;
        self.selected[Tab::Jobs] = self.jobs.len() - 1;
    }

    pub fn on_key(&mut self, k: KeyEvent) {
        if k.modifiers.contains(KeyModifiers::CONTROL) && k.code == KeyCode::Char('c') {
            self.quit = true;
            return;
        }
        match &mut self.mode {
            Mode::Help => {
                self.mode = Mode::Normal;
                return;
            }
            Mode::Form(form) => {
                match form.on_key(k) {
                    super::forms::FormResult::Editing => {}
                    super::forms::FormResult::Cancel => self.mode = Mode::Normal,
                    super::forms::FormResult::Submit => {
                        let form = form.clone();
                        self.mode = Mode::Normal;
                        match form.to_job(&self.runs) {
                            Ok(spec) => self.start_job(spec),
                            Err(e) => self.message = format!("cannot start: {e}"),
                        }
                    }
                }
                return;
            }
            Mode::Normal => {}
        }
        match k.code {
            KeyCode::Char('q') => self.quit = true,
            KeyCode::Char('?') | KeyCode::Char('h') => self.mode = Mode::Help,
            KeyCode::Tab | KeyCode::Right => self.show_tab(self.tab.next()),
            KeyCode::BackTab | KeyCode::Left => self.show_tab(self.tab.prev()),
            KeyCode::Char(c) if Tab::of_digit(c).is_some() => {
                self.show_tab(Tab::of_digit(c).unwrap_or(self.tab))
            }
            KeyCode::Down | KeyCode::Char('j') => {
                let n = self.len(self.tab);
                let row = &mut self.selected[self.tab];
                *row = (*row + 1).min(n.saturating_sub(1));
                self.sample = 0;
                self.request_info();
            }
            KeyCode::Up | KeyCode::Char('k') => {
                let row = &mut self.selected[self.tab];
                *row = row.saturating_sub(1);
                self.sample = 0;
                self.request_info();
            }
            KeyCode::Char('r') => self.refresh(),
            KeyCode::Char(']') => {
                self.sample = (self.sample + 1).min(self.browsed().saturating_sub(1))
            }
            KeyCode::Char('[') => self.sample = self.sample.saturating_sub(1),
            KeyCode::Char('v') => self.view_recording(),
            _ => match self.tab {
                Tab::Datasets => self.on_datasets_key(k),
                Tab::Checkpoints => self.on_checkpoints_key(k),
                Tab::Experiments => self.on_experiments_key(k),
                Tab::Jobs => self.on_jobs_key(k),
            },
        }
    }

    /// The recording of the selection: the newest `.rrd` in its folder (a job's: the one it
    /// writes).
    pub fn recording(&self) -> Option<PathBuf> {
        use crate::record::view::newest_rrd;
        match self.tab {
            Tab::Datasets => self.selected_dataset().and_then(|d| newest_rrd(&d.dir)),
            Tab::Checkpoints => self.selected_checkpoint().and_then(|c| newest_rrd(&c.dir)),
            Tab::Experiments => self.selected_experiment().and_then(|e| newest_rrd(&e.dir)),
            Tab::Jobs => self
                .selected_job()
                .and_then(|j| j.spec.rrd())
                .filter(|p| p.is_file()),
        }
    }

    /// `v`: opens the selection's recording (natively with a display, else served to a web
    /// browser, the address and the ssh line in the message bar).
    fn view_recording(&mut self) {
        let Some(rrd) = self.recording() else {
            self.message = "no recording for this selection (record one: dlo record dataset|eval, or train with a recording)".into();
            return;
        };
        self.close_viewer();
        match crate::record::view::open(&rrd, &Default::default()) {
            Ok(v) => {
                self.message = v.instructions.replace('\n', "; ");
                self.viewer = Some(v.child);
            }
            Err(e) => self.message = e.to_string(),
        }
    }

    /// Stops the viewer `v` started, if it still runs.
    pub fn close_viewer(&mut self) {
        if let Some(mut c) = self.viewer.take() {
            c.kill();
        }
    }

    fn show_tab(&mut self, tab: Tab) {
        self.tab = tab;
        self.sample = 0;
        self.request_info();
    }

    /// `g` generate, `t` train on the selected dataset.
    fn on_datasets_key(&mut self, k: KeyEvent) {
        match k.code {
            KeyCode::Char('g') => self.mode = Mode::Form(Form::generate()),
            KeyCode::Char('f') => self.start_job(super::jobs::JobSpec::FetchPaper),
            KeyCode::Char('t') => match self.selected_dataset() {
                Some(d) => self.mode = Mode::Form(Form::train(&d.dir, None)),
                None => self.message = "no dataset selected: generate one first (g)".into(),
            },
            _ => {}
        }
    }

    /// `t` fine-tune, `e` evaluate the selected checkpoint.
    fn on_checkpoints_key(&mut self, k: KeyEvent) {
        let Some(c) = self.selected_checkpoint() else {
            if matches!(k.code, KeyCode::Char('t' | 'e' | 'x')) {
                self.message = "no checkpoint selected".into();
            }
            return;
        };
        match k.code {
            KeyCode::Char('t') => match &c.manifest {
                Ok(m) => {
                    self.mode =
                        Mode::Form(Form::train(Path::new(&m.dataset.path), Some((&c.dir, m))))
                }
                Err(e) => self.message = e.clone(),
            },
            KeyCode::Char('e') => {
                let names: Vec<String> = self
                    .datasets
                    .iter()
                    .map(|d| d.dir.display().to_string())
                    .collect();
                self.mode = Mode::Form(Form::eval(&c.dir, names));
            }
            KeyCode::Char('x') => self.mode = Mode::Form(Form::export(&c.dir)),
            _ => {}
        }
    }

    /// `s` start a sweep, `S` submit the selected one to Slurm.
    fn on_experiments_key(&mut self, k: KeyEvent) {
        match k.code {
            KeyCode::Char('s') => self.mode = Mode::Form(Form::sweep()),
            KeyCode::Char('S') => match self.selected_experiment() {
                None => self.message = "no sweep selected".into(),
                Some(_) if !sbatch_available() => {
                    self.message = "sbatch is not on PATH: no Slurm here".into()
                }
                Some(e) => match &e.spec {
                    Ok(spec) => {
                        let job = JobSpec::SlurmSubmit {
                            spec: spec.clone(),
                            quick: e.dir.join("quick").exists(),
                        };
                        self.start_job(job);
                    }
                    Err(err) => self.message = err.clone(),
                },
            },
            _ => {}
        }
    }

    /// `c` cancel the selected job.
    fn on_jobs_key(&mut self, k: KeyEvent) {
        if k.code != KeyCode::Char('c') {
            return;
        }
        match self.selected_job() {
            Some(j) if j.status == JobStatus::Running => {
                j.cancel();
                self.message = format!("cancelling job {} (it stops after its current step)", j.id);
            }
            Some(_) => self.message = "that job is not running".into(),
            None => {}
        }
    }

    pub fn form_kind(&self) -> Option<&FormKind> {
        match &self.mode {
            Mode::Form(f) => Some(&f.kind),
            _ => None,
        }
    }
}

/// Whether Slurm's `sbatch` is on PATH.
pub(crate) fn sbatch_available() -> bool {
    std::env::var_os("PATH")
        .map(|p| std::env::split_paths(&p).any(|d| d.join("sbatch").is_file()))
        .unwrap_or(false)
}

#[cfg(test)]
mod tab_tests {
    use super::*;

    #[test]
    fn tabs_wrap_and_digits_pick_them() {
        assert_eq!(Tab::Datasets.prev(), Tab::Jobs);
        assert_eq!(Tab::Jobs.next(), Tab::Datasets);
        for t in Tab::ALL {
            assert_eq!(t.next().prev(), t);
        }
        assert_eq!(Tab::of_digit('1'), Some(Tab::Datasets));
        assert_eq!(Tab::of_digit('4'), Some(Tab::Jobs));
        assert_eq!(Tab::of_digit('0'), None);
        assert_eq!(Tab::of_digit('5'), None);
        assert_eq!(Tab::of_digit('x'), None);
    }

    #[test]
    fn each_tab_keeps_its_own_row() {
        let mut s = Selection::default();
        s[Tab::Jobs] = 3;
        s[Tab::Checkpoints] = 9;
        s.clamp(Tab::Checkpoints, 4);
        s.clamp(Tab::Datasets, 0);
        assert_eq!(
            (s[Tab::Datasets], s[Tab::Checkpoints], s[Tab::Jobs]),
            (0, 3, 3)
        );
    }
}
