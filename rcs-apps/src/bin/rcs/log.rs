//! `rcs log info|check|recover|diff`: inspect, validate, salvage and compare MCAP logs.

use std::path::PathBuf;
use std::process::ExitCode;

use rcs_log::recorder::STATS_TOPIC;
use rcs_log::{CheckStatus, DiffOutcome, ReadLimits};

/// Inspect, validate, recover and compare MCAP logs.
#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(subcommand)]
    command: LogCommand,
}

#[derive(clap::Subcommand, Debug)]
enum LogCommand {
    /// Channels, schemas, message counts, time range and metadata.
    Info {
        /// The log.
        log: PathBuf,
        /// Print JSON.
        #[arg(long)]
        json: bool,
        /// Print metadata values in full (the hierarchy text can be long).
        #[arg(long)]
        full: bool,
    },
    /// Validate every record and CRC. Exit 0 clean, 1 damaged, 2 unreadable.
    Check {
        /// The log.
        log: PathBuf,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Write the readable prefix and every intact chunk after damage to OUT.
    Recover {
        /// The damaged log.
        log: PathBuf,
        /// The file to write.
        out: PathBuf,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Compare message contents. Exit 0 identical, 1 different (first difference printed).
    Diff {
        /// First log.
        a: PathBuf,
        /// Second log.
        b: PathBuf,
        /// Topics to leave out (repeatable).
        #[arg(long = "ignore")]
        ignore: Vec<String>,
        /// Compare only these topics (repeatable), e.g. the channels a replay recomputed.
        #[arg(long = "only")]
        only: Vec<String>,
        /// Also compare the recorder's own statistics channel.
        #[arg(long)]
        with_stats: bool,
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
}

fn ns(t: Option<u64>) -> String {
    t.map_or_else(|| "-".to_string(), |t| format!("{:.6} s", t as f64 * 1e-9))
}

fn shorten(v: &str, full: bool) -> String {
    if full || v.len() <= 80 {
        v.to_string()
    } else {
        let cut = (0..=77).rev().find(|&i| v.is_char_boundary(i)).unwrap_or(0);
        format!("{}... ({} bytes)", v[..cut].replace('\n', "\\n"), v.len())
    }
}

/// Run `rcs log`.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let limits = ReadLimits::default();
    match args.command {
        LogCommand::Info { log, json, full } => {
            let info = rcs_log::info(&log, limits)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&info)?);
            } else {
                println!("file:      {}", log.display());
                println!("library:   {}", info.library);
                println!(
                    "messages:  {} in {} chunks ({:?})",
                    info.messages, info.scan.chunks, info.chunks_by_compression
                );
                println!("time:      {} .. {}", ns(info.start_ns), ns(info.end_ns));
                println!(
                    "size:      {} bytes ({} compressed / {} uncompressed chunk bytes)",
                    info.scan.file_bytes, info.chunk_bytes.0, info.chunk_bytes.1
                );
                println!("channels:");
                for c in &info.channels {
                    let lvl = c.metadata.get("level").map_or("", String::as_str);
                    let node = c.metadata.get("node").map_or("", String::as_str);
                    println!(
                        "  {:>3} {:<32} {:>8} msgs  {} {}/{}  level={lvl} node={node}  {} .. {}",
                        c.id,
                        c.topic,
                        c.messages,
                        c.schema_name,
                        c.message_encoding,
                        c.schema_encoding,
                        ns(c.first_ns),
                        ns(c.last_ns)
                    );
                }
                println!("metadata:");
                for (name, map) in &info.metadata {
                    println!("  {name}:");
                    for (k, v) in map {
                        println!("    {k} = {}", shorten(v, full));
                    }
                }
                if !info.scan.is_clean() {
                    println!(
                        "damage:    {} findings (run `rcs log check`)",
                        info.scan.damage_count
                    );
                }
            }
            Ok(ExitCode::SUCCESS)
        }
        LogCommand::Check { log, json } => {
            let r = rcs_log::check(&log, limits);
            if json {
                println!("{}", serde_json::to_string_pretty(&r)?);
            } else {
                match (&r.status, &r.scan) {
                    (CheckStatus::Clean, Some(s)) => println!(
                        "{}: clean ({} messages in {} chunks, {} bytes)",
                        log.display(),
                        s.messages,
                        s.chunks,
                        s.file_bytes
                    ),
                    (CheckStatus::Damaged, Some(s)) => {
                        println!(
                            "{}: damaged, {} findings; {} intact chunks ({} messages), {} damaged; clean prefix {} of {} bytes",
                            log.display(),
                            s.damage_count,
                            s.chunks,
                            s.messages,
                            s.bad_chunks,
                            s.clean_prefix_bytes,
                            s.file_bytes
                        );
                        for d in &s.damages {
                            println!("  {d}");
                        }
                        if s.damage_count > s.damages.len() as u64 {
                            println!("  ... {} more", s.damage_count - s.damages.len() as u64);
                        }
                    }
                    _ => println!(
                        "{}: unreadable: {}",
                        log.display(),
                        r.error.as_deref().unwrap_or("?")
                    ),
                }
            }
            Ok(ExitCode::from(r.exit_code()))
        }
        LogCommand::Recover { log, out, json } => {
            let r = rcs_log::recover(&log, &out, limits)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&r)?);
            } else {
                println!(
                    "{} -> {}: {} messages from {} intact chunks ({} damaged chunks skipped, {} orphan messages), up to {}; {} damage findings",
                    log.display(),
                    out.display(),
                    r.messages,
                    r.chunks,
                    r.bad_chunks,
                    r.orphan_messages,
                    ns(r.last_log_time_ns),
                    r.damages.len()
                );
            }
            Ok(ExitCode::SUCCESS)
        }
        LogCommand::Diff {
            a,
            b,
            ignore,
            only,
            with_stats,
            json,
        } => {
            let mut skip: Vec<&str> = ignore.iter().map(String::as_str).collect();
            if !with_stats {
                skip.push(STATS_TOPIC);
            }
            let only: Vec<&str> = only.iter().map(String::as_str).collect();
            let d = rcs_log::diff_topics(&a, &b, &skip, &only, limits)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&d)?);
            }
            match d {
                DiffOutcome::Identical { messages } => {
                    if !json {
                        println!("identical: {messages} messages");
                    }
                    Ok(ExitCode::SUCCESS)
                }
                DiffOutcome::Different {
                    topic,
                    log_time_ns,
                    what,
                } => {
                    if !json {
                        println!("different: {topic} at {}: {what}", ns(log_time_ns));
                    }
                    Ok(ExitCode::from(1))
                }
            }
        }
    }
}
